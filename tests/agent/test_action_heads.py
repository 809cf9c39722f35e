"""The bins and mixture heads and observation normalisation, end to end: train, save, load, act."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from agent.checkpoint import CheckpointError, load_checkpoint, read_meta
from agent.config import preset_config
from agent.pcn import DEFAULT_ACTION_BINS, DEFAULT_ACTION_COMPONENTS, PCNTrainer


def _inputs(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    obs = rng.uniform(0, 4, (64, 2)).astype(np.float32)
    desired = np.column_stack([-rng.integers(1, 7, 64), rng.uniform(0, 6, 64)]).astype(np.float32)
    return obs, desired, rng.integers(1, 7, 64).astype(np.float32)


@pytest.mark.parametrize("head", ["bins", "mixture"])
def test_a_head_trains_saves_and_loads_with_identical_actions(head: str, tmp_path: Path) -> None:
    config = preset_config(
        "ccdst-v0",
        total_timesteps=600,
        seed=0,
        eval_every=0,
        action_head=head,
        quantize_actions=False,
        normalize_observations=True,
    )
    trainer = PCNTrainer(config)
    result = trainer.train()
    assert result.steps >= 600 and 0.0 <= result.metrics["fidelity"] <= 1.0
    # the warm-up episodes' statistics normalise observations (CCDST starts at the origin and goes down)
    shift = trainer.model.obs_shift.numpy()
    assert shift[1] > 0.2 and np.all(trainer.model.obs_scale.numpy() > 0)
    folder = trainer.save(tmp_path / head)
    meta = read_meta(folder)
    assert meta.format_version == 3 and meta.model.action_head == head and meta.model.normalize_observations
    assert meta.model.action_bins == (DEFAULT_ACTION_BINS if head == "bins" else 0)
    assert meta.model.action_components == (DEFAULT_ACTION_COMPONENTS if head == "mixture" else 0)
    loaded = load_checkpoint(folder)
    np.testing.assert_array_equal(loaded.policy.model.obs_shift.numpy(), shift)
    obs, desired, horizon = _inputs()
    actions = loaded.policy.act(obs, desired, horizon)
    np.testing.assert_array_equal(trainer.policy.act(obs, desired, horizon), actions)
    assert np.all((actions >= 0.0) & (actions <= 1.0))
    # the saved front is what the loaded policy achieves on the saved commands
    env = loaded.make_env()
    from agent.evaluation import run_episode

    for point in loaded.front.points:
        achieved, _ = run_episode(loaded.policy, env, np.array(point.desired_return), point.desired_horizon, seed=0)
        np.testing.assert_allclose(achieved, point.achieved_return, rtol=1e-6)
    trainer.close()


def test_bins_actions_are_bin_values_refined_within_the_bounds(tmp_path: Path) -> None:
    trainer = PCNTrainer(
        preset_config("ccdst-v0", total_timesteps=300, seed=3, eval_every=0, action_head="bins", quantize_actions=False)
    )
    trainer.train()
    values = trainer.model.bin_values.numpy()
    np.testing.assert_allclose(values[0], np.linspace(0.0, 1.0, DEFAULT_ACTION_BINS), atol=1e-7)
    obs, desired, horizon = _inputs(1)
    with torch.no_grad():
        logits = trainer.model(torch.from_numpy(obs), torch.from_numpy(desired), torch.from_numpy(horizon)[:, None])
    best = values[0][logits.argmax(-1).numpy()[:, 0]]
    actions = trainer.policy.act(obs, desired, horizon)[:, 0]
    # the refinement stays within a bin of the most likely bin's value
    assert np.all(np.abs(actions - best) <= 1.0 / (DEFAULT_ACTION_BINS - 1) + 1e-6)
    trainer.close()


def test_version_1_checkpoints_load_with_the_regression_head(ccdst_mse_checkpoint: Path, tmp_path: Path) -> None:
    old = tmp_path / "v1"
    shutil.copytree(ccdst_mse_checkpoint, old)
    meta_path, front_path = old / "checkpoint.json", old / "front.json"
    meta = json.loads(meta_path.read_text())
    meta["format_version"] = 1
    for name in ("action_head", "action_bins", "action_components", "normalize_observations"):
        del meta["model"][name]
    meta_path.write_text(json.dumps(meta))
    front = json.loads(front_path.read_text())
    front_path.write_text(json.dumps({**front, "format_version": 1}))
    loaded = load_checkpoint(old)
    assert loaded.policy.model.spec.action_head == "mse" and not loaded.policy.model.spec.normalize_observations
    # a head the weights do not match is a broken checkpoint, not a crash
    meta["model"].update(action_head="bins", action_bins=21, tanh_output=False)
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError):
        load_checkpoint(old)


def test_heads_need_bounded_continuous_actions() -> None:
    import mo_gymnasium  # noqa: F401  (registers deep-sea-treasure-v0, a discrete task)

    with pytest.raises(ValueError, match="bins head needs a Box action space"):
        PCNTrainer(preset_config("deep-sea-treasure-v0", total_timesteps=10, action_head="bins"))
    with pytest.raises(ValueError, match="tanh_output is for the mse head"):
        preset_config("ccdst-v0", action_head="mixture", tanh_output=True)


def test_quantized_bins_store_and_act_on_bin_values_only() -> None:
    config = preset_config(
        "ccdst-v0", total_timesteps=400, seed=2, eval_every=0, action_head="bins", action_bins=11, quantize_actions=True
    )
    trainer = PCNTrainer(config)
    trainer.train()
    grid = np.linspace(0.0, 1.0, 11)
    stored = np.concatenate([e.actions.reshape(-1) for e in trainer.buffer.episodes])
    # noisy and random actions alike were moved to the grid before the environment saw them
    assert np.abs(stored[:, None] - grid[None]).min(axis=1).max() < 1e-6
    assert len(np.unique(np.round(stored, 6))) > 3  # and exploration still varies them
    obs, desired, horizon = _inputs(2)
    acted = trainer.policy.act(obs, desired, horizon)[:, 0]
    assert np.abs(acted[:, None] - grid[None]).min(axis=1).max() < 1e-6
    assert trainer.model.spec.quantized
    trainer.close()
    with pytest.raises(ValueError, match="quantize_actions needs the bins head"):
        PCNTrainer(preset_config("ccdst-v0", total_timesteps=10, action_head="mse", quantize_actions=True))
