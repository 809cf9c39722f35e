"""The batched rollout: many commands in lock-step, each episode exactly its single rollout."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agent.checkpoint import load_checkpoint
from agent.command import Command
from agent.rollout import ROW_BLOCK, StepRecord, act_rows, rollout_batch, rollout_command


def assert_same_records(batched: list[StepRecord], single: list[StepRecord]) -> None:
    assert len(batched) == len(single)
    for mine, theirs in zip(batched, single, strict=True):
        assert mine.t == theirs.t
        for name in ("observation", "action", "reward", "accrued_return", "desired_return"):
            np.testing.assert_array_equal(getattr(mine, name), getattr(theirs, name), err_msg=f"{name} at t={mine.t}")
        assert (mine.desired_horizon, mine.terminated, mine.truncated) == (
            theirs.desired_horizon,
            theirs.terminated,
            theirs.truncated,
        )


def grid_commands(reward_dim: int, low: np.ndarray, high: np.ndarray, count: int, horizons: list[int]) -> list[Command]:
    rng = np.random.default_rng(3)
    returns = rng.uniform(low, high, size=(count, reward_dim))
    return [Command.validated(r, horizons[k % len(horizons)], reward_dim) for k, r in enumerate(returns)]


def batched_and_single(checkpoint: Any, commands: list[Command], seeds: list[int | None], max_steps: int) -> None:
    policy = checkpoint.policy
    envs = [checkpoint.make_env() for _ in commands]
    per_episode: dict[int, list[StepRecord]] = {i: [] for i in range(len(commands))}
    running_counts = []
    for records in rollout_batch(policy, envs, commands, seeds, max_steps=max_steps):
        running_counts.append(len(records))
        for i, record in records:
            per_episode[i].append(record)
    # finished episodes drop out: the number stepping never grows, and every episode ends once
    assert running_counts == sorted(running_counts, reverse=True) and running_counts[0] == len(commands)
    env = checkpoint.make_env()
    for i, command in enumerate(commands):
        assert per_episode[i][-1].done and not any(r.done for r in per_episode[i][:-1])
        single = list(rollout_command(policy, env, command, seed=seeds[i], max_steps=max_steps))
        assert_same_records(per_episode[i], single)


def test_each_batched_ccdst_episode_is_its_single_rollout(ccdst_checkpoint: Path) -> None:
    checkpoint = load_checkpoint(ccdst_checkpoint)
    commands = grid_commands(2, np.array([-7.0, 0.0]), np.array([0.0, 7.0]), 37, [1, 2, 3, 4, 5, 6, 8])
    batched_and_single(checkpoint, commands, [0] * len(commands), max_steps=50)


def test_each_batched_lander_episode_is_its_single_rollout(tiny_trainings: Any) -> None:
    """The lander's episodes are long and chaotic: an action a last bit off changes the landing."""
    checkpoint = load_checkpoint(tiny_trainings.checkpoints_dir / "lander-tiny")
    low, high = np.array([-100.0, -50.0, -60.0, -5.0]), np.array([100.0, 150.0, 0.0, 0.0])
    commands = grid_commands(4, low, high, 20, [40, 120, 300])
    batched_and_single(checkpoint, commands, [k % 3 for k in range(20)], max_steps=150)


def test_a_row_gets_the_same_action_in_any_batch(ccdst_checkpoint: Path, tiny_trainings: Any) -> None:
    """What makes the two rollouts agree: `act_rows` gives a row the same bits alone and among others."""
    for folder in (ccdst_checkpoint, tiny_trainings.checkpoints_dir / "lander-tiny"):
        checkpoint = load_checkpoint(folder)
        policy = checkpoint.policy
        obs_dim = checkpoint.meta.spaces.observation.shape[0]
        rng = np.random.default_rng(0)
        rows = 3 * ROW_BLOCK + 5
        observations = rng.normal(size=(rows, obs_dim)).astype(np.float32)
        returns = rng.normal(scale=20.0, size=(rows, policy.reward_dim)).astype(np.float32)
        horizons = rng.integers(1, 200, size=rows).astype(np.float32)
        together = act_rows(policy, observations, returns, horizons)
        assert together.shape[0] == rows
        for start, count in [(0, 1), (7, 1), (3, 2), (10, 15), (0, 16), (20, 17), (1, rows - 1)]:
            part = slice(start, start + count)
            np.testing.assert_array_equal(
                act_rows(policy, observations[part], returns[part], horizons[part]), together[part]
            )


def test_mismatched_batches_and_bad_commands_are_refused(ccdst_checkpoint: Path) -> None:
    checkpoint = load_checkpoint(ccdst_checkpoint)
    command = Command.validated([-1.0, 1.0], 1, 2)
    with pytest.raises(ValueError, match="2 environments, 1 commands and 1 seeds"):
        next(rollout_batch(checkpoint.policy, [checkpoint.make_env()] * 2, [command], [0]))
    with pytest.raises(ValueError, match="needs 2 values"):
        next(rollout_batch(checkpoint.policy, [checkpoint.make_env()], [Command.validated([1.0], 1, 1)], [0]))
