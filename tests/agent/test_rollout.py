"""The one rollout generator: records, countdown, early stop, and validation."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from agent.checkpoint import load_checkpoint
from agent.command import Command
from agent.evaluation import run_episode
from agent.rollout import rollout, rollout_command


def test_records_accumulate_rewards_and_count_the_command_down(ccdst_checkpoint: Path) -> None:
    checkpoint = load_checkpoint(ccdst_checkpoint)
    env = checkpoint.make_env()
    desired = np.array([-3.0, 5.0], dtype=np.float32)
    records = list(rollout(checkpoint.policy, env, desired, 3, seed=0))
    assert records[-1].done and not any(r.done for r in records[:-1])
    assert [r.t for r in records] == list(range(len(records)))
    total = np.zeros(2)
    command = desired.astype(np.float64)
    for k, record in enumerate(records):
        total += record.reward
        command = np.minimum(command - record.reward, checkpoint.policy.max_return)
        np.testing.assert_allclose(record.accrued_return, total, rtol=1e-6)
        np.testing.assert_allclose(record.desired_return, command, rtol=1e-6)
        assert record.desired_horizon == max(3 - (k + 1), 1)
        assert 0.0 <= record.action[0] <= 1.0
    achieved, length = run_episode(checkpoint.policy, env, desired, 3, seed=0)
    np.testing.assert_array_equal(achieved, records[-1].accrued_return)
    assert length == len(records)


class StepCounter(gym.Wrapper):
    """Counts the environment steps taken through it."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.steps = 0

    def step(self, action):  # type: ignore[no-untyped-def]
        self.steps += 1
        return self.env.step(action)


def test_frames_when_asked(ccdst_checkpoint: Path) -> None:
    checkpoint = load_checkpoint(ccdst_checkpoint)
    env = checkpoint.make_env(render_mode="rgb_array")
    generator = rollout(checkpoint.policy, env, np.array([-6.0, 6.0]), 6, seed=0, render=True)
    first = next(generator)
    assert first.frame is not None and first.frame.ndim == 3 and first.frame.dtype == np.uint8
    assert first.frame.shape[2] == 3
    generator.close()


def test_closing_early_takes_no_further_step(ccdst_checkpoint: Path) -> None:
    checkpoint = load_checkpoint(ccdst_checkpoint)
    env = StepCounter(checkpoint.make_env())
    full = list(rollout(checkpoint.policy, env, np.array([-6.0, 6.0]), 6, seed=0))
    assert len(full) > 2 and env.steps == len(full)  # this command takes several steps
    env.steps = 0
    generator = rollout(checkpoint.policy, env, np.array([-6.0, 6.0]), 6, seed=0)
    first, second = next(generator), next(generator)
    generator.close()  # a consumer that stops early just closes the generator
    assert env.steps == 2 and (first.t, second.t) == (0, 1)
    with pytest.raises(StopIteration):
        next(generator)
    assert env.steps == 2  # a closed rollout never steps the environment again
    np.testing.assert_array_equal(second.accrued_return, full[1].accrued_return)


def test_a_validated_command_is_converted_once(ccdst_checkpoint: Path) -> None:
    checkpoint = load_checkpoint(ccdst_checkpoint)
    command = Command.for_checkpoint(checkpoint, [-3.0, 5.0], 3)
    assert command.desired_return.dtype == np.float32 and not command.desired_return.flags.writeable
    env = checkpoint.make_env()
    by_command = [r.accrued_return for r in rollout_command(checkpoint.policy, env, command, seed=0)]
    by_values = [r.accrued_return for r in rollout(checkpoint.policy, env, np.array([-3.0, 5.0]), 3, seed=0)]
    np.testing.assert_array_equal(by_command, by_values)


@pytest.mark.parametrize(
    ("desired", "horizon", "message"),
    [
        ([1.0], 3, "needs 2 values"),
        ([np.nan, 1.0], 3, "finite"),
        ([1.0, np.inf], 3, "finite"),
        ([1.0, 1.0], 0, "positive integer"),
        ([1.0, 1.0], -2, "positive integer"),
        ([1.0, 1.0], 2.5, "positive integer"),
    ],
)
def test_bad_commands_are_rejected(ccdst_checkpoint: Path, desired: list[float], horizon: float, message: str) -> None:
    checkpoint = load_checkpoint(ccdst_checkpoint)
    with pytest.raises(ValueError, match=message):
        next(rollout(checkpoint.policy, checkpoint.make_env(), np.array(desired), horizon))
