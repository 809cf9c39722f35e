"""The one rollout generator: records, countdown, early stop, and validation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agent.checkpoint import load_checkpoint
from agent.rollout import episode_return, rollout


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
    achieved, length = episode_return(checkpoint.policy, env, desired, 3, seed=0)
    np.testing.assert_array_equal(achieved, records[-1].accrued_return)
    assert length == len(records)


def test_frames_when_asked_and_early_close(ccdst_checkpoint: Path) -> None:
    checkpoint = load_checkpoint(ccdst_checkpoint)
    env = checkpoint.make_env(render_mode="rgb_array")
    generator = rollout(checkpoint.policy, env, np.array([-6.0, 6.0]), 6, seed=0, render=True)
    first = next(generator)
    assert first.frame is not None and first.frame.ndim == 3 and first.frame.dtype == np.uint8
    generator.close()  # a consumer that stops early just closes the generator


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
