"""Shared fixtures: tiny trained checkpoints, made once per test session with the real trainer."""

from __future__ import annotations

import importlib.util
import os
import shutil
import sqlite3
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import pytest

# Rendering and Box2D must never try to open a window in CI.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")


def _load_bench_script(name: str) -> ModuleType:
    path = Path(__file__).resolve().parents[1] / "bench" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # a dataclass in the script looks its module up
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def bench_script() -> Callable[[str], ModuleType]:
    """Loads `bench/<name>.py` as a module (the benchmark scripts are not a package)."""
    return _load_bench_script


def train_checkpoint(out: Path, env_id: str, steps: int, seed: int = 0, **overrides: object) -> Path:
    """Train a tiny PCN with the real trainer and save its checkpoint folder."""
    from agent.config import preset_config
    from agent.pcn import PCNTrainer

    config = preset_config(env_id, total_timesteps=steps, seed=seed, **overrides)
    trainer = PCNTrainer(config, command=f"test fixture: {env_id} {steps} steps")
    try:
        result = trainer.train()
        trainer.save(out, wall_time=result.wall_time)
    finally:
        trainer.close()
    return out


@pytest.fixture(scope="session")
def ccdst_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A ccdst-v0 checkpoint trained for 1,500 steps (about two seconds)."""
    return train_checkpoint(tmp_path_factory.mktemp("ckpt") / "ccdst-tiny", "ccdst-v0", 1_500)


@pytest.fixture(scope="session")
def ccdst_mse_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A ccdst-v0 checkpoint with the thesis's regression head (the only head of format version 1)."""
    out = tmp_path_factory.mktemp("ckpt") / "ccdst-mse"
    return train_checkpoint(out, "ccdst-v0", 600, action_head="mse", quantize_actions=False)


# Tiny real trainings shared by the server, viser and browser suites: trained once per session with
# the real `pcn train` (CCDST and the 4-objective lunar lander, side by side), then copied into each
# suite's own folder so no suite sees another's additions.
TINY_TRAININGS: dict[str, list[str]] = {
    # a few evaluations along the way, so runs have a front's evolution to show
    "ccdst-tiny": ["--env", "ccdst-v0", "--steps", "600", "--eval-every", "200"],
    "lander-tiny": [
        "--env",
        "mo-lunar-lander-continuous-deterministic-v0",
        "--steps",
        "2000",
        "--eval-every",
        "0",
        "--num-model-updates",
        "5",
        "--eval-max-points",
        "3",
    ],
}


@dataclass(frozen=True)
class TinyTrainings:
    """A checkpoints folder (one folder per TINY_TRAININGS name) and the run store of those runs."""

    checkpoints_dir: Path
    store_path: Path

    def copy_to(self, destination: Path) -> TinyTrainings:
        destination.mkdir(parents=True, exist_ok=True)
        checkpoints = destination / "checkpoints"
        shutil.copytree(self.checkpoints_dir, checkpoints)
        store = destination / "store.sqlite"
        if (self.store_path.parent / "runs").is_dir():  # the runs' kept evaluations, next to the store
            shutil.copytree(self.store_path.parent / "runs", destination / "runs")
        with sqlite3.connect(self.store_path) as source, sqlite3.connect(store) as target:
            source.backup(target)  # consistent even in WAL mode, unlike a file copy
            # the runs' checkpoint paths must point at the copies
            target.execute(
                "UPDATE runs SET checkpoint = replace(checkpoint, ?, ?)",
                (str(self.checkpoints_dir.resolve()), str(checkpoints.resolve())),
            )
        return TinyTrainings(checkpoints, store)


@pytest.fixture(scope="session")
def tiny_trainings(tmp_path_factory: pytest.TempPathFactory) -> TinyTrainings:
    base = tmp_path_factory.mktemp("tiny-trainings")
    checkpoints, store = base / "checkpoints", base / "store.sqlite"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    processes = {
        name: subprocess.Popen(
            [
                sys.executable,
                "-m",
                "agent.cli",
                "train",
                *args,
                "--seed",
                "0",
                "--out",
                str(checkpoints / name),
                "--store",
                str(store),
                "--run-id",
                f"{name}-run",
                "--no-progress",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=env,
        )
        for name, args in TINY_TRAININGS.items()
    }
    for name, process in processes.items():
        output, _ = process.communicate(timeout=300)
        assert process.returncode == 0, f"training the {name} fixture failed:\n{output.decode()}"
    return TinyTrainings(checkpoints, store)
