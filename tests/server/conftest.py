"""Fixtures for the server tests: tiny seeded checkpoints trained once per session, and apps on tmp paths.

The checkpoints come from real `pcn train` runs (CCDST and the lunar lander, trained side by side
in a few seconds), so the server is tested against exactly what the trainer writes.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest
from server_helpers import CCDST, LANDER, AppFactory, Trained

from server.app import create_app
from server.settings import Settings

if TYPE_CHECKING:
    from fastapi.testclient import TestClient


def pytest_configure(config: pytest.Config) -> None:
    # Starlette nudges towards httpx2, which is not installed; httpx works and is what we pin.
    # (Registered before the test modules import the TestClient, which is why conftest does not.)
    config.addinivalue_line("filterwarnings", "ignore:Using `httpx` with `starlette.testclient`")


_TRAININGS = {
    CCDST: ["--env", "ccdst-v0", "--steps", "600", "--num-model-updates", "10"],
    LANDER: [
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


@pytest.fixture(scope="session")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Trained:
    base = tmp_path_factory.mktemp("trained")
    checkpoints, store = base / "checkpoints", base / "store.sqlite"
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
        )
        for name, args in _TRAININGS.items()
    }
    for name, process in processes.items():
        output, _ = process.communicate(timeout=180)
        assert process.returncode == 0, f"training the {name} fixture failed:\n{output.decode()}"
    return Trained(checkpoints, store)


@pytest.fixture
def trained_settings(trained: Trained, tmp_path: Path) -> Settings:
    """Default settings (loopback host checks included) on the trained checkpoints."""
    return Settings(
        checkpoints_dir=trained.checkpoints_dir, store_path=trained.store_path, frontend_dir=tmp_path / "no-frontend"
    )


@pytest.fixture
def checkpoints_copy(trained: Trained, tmp_path: Path) -> Path:
    """A writable copy of the trained CCDST checkpoint folder, for tests that add or break folders."""
    folder = tmp_path / "checkpoints"
    folder.mkdir()
    shutil.copytree(trained.checkpoint(CCDST), folder / CCDST)
    return folder


@pytest.fixture
def make_client(trained: Trained, tmp_path: Path) -> Iterator[AppFactory]:
    """Build an app on the trained checkpoints (overridable settings) and enter its TestClient."""
    clients: list[TestClient] = []

    from fastapi.testclient import TestClient

    def make(**overrides: Any) -> TestClient:
        values: dict[str, Any] = {
            "checkpoints_dir": trained.checkpoints_dir,
            "store_path": trained.store_path,
            "frontend_dir": tmp_path / "no-frontend",
            "baselines_dir": None,
            "allowed_hosts": ["testserver"],  # the TestClient's host; the defaults are tested on their own
            "sse_poll_seconds": 0.05,
            "shutdown_grace_seconds": 10,
            **overrides,
        }
        client = TestClient(create_app(Settings(**values)))
        client.__enter__()
        clients.append(client)
        return client

    yield make
    for client in reversed(clients):
        client.__exit__(None, None, None)


@pytest.fixture
def client(make_client: AppFactory) -> TestClient:
    return make_client()
