"""Shared fixtures: tiny trained checkpoints, made once per test session with the real trainer."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# Rendering and Box2D must never try to open a window in CI.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")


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
