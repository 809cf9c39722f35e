"""One validated command type: what it accepts, what it rejects (with words), and its float32 copy."""

from __future__ import annotations

import numpy as np
import pytest

from agent.command import MAX_COMMAND_VALUE, Command


def test_a_valid_command_is_float32_and_read_only() -> None:
    command = Command.validated([0.7, -3], 6.0, 2)
    assert command.desired_return.dtype == np.float32
    np.testing.assert_array_equal(command.desired_return, np.float32([0.7, -3.0]))
    assert command.desired_horizon == 6 and isinstance(command.desired_horizon, int)
    with pytest.raises(ValueError):
        command.desired_return[0] = 1.0  # held once, never changed by a rollout


@pytest.mark.parametrize(
    ("desired", "horizon", "options", "message"),
    [
        ([1.0], 3, {}, "needs 2 values, got 1"),
        (
            [1.0],
            3,
            {"objective_names": ("time", "treasure"), "env_id": "ccdst-v0"},
            r"2 values \(time, treasure\) for ccdst-v0",
        ),
        ([np.nan, 1.0], 3, {}, "finite"),
        ([1.0, -np.inf], 3, {}, "finite"),
        ([1.0, 2 * MAX_COMMAND_VALUE], 3, {}, "between"),
        ([1.0, 1.0], 0, {}, "positive integer"),
        ([1.0, 1.0], 2.5, {}, "positive integer"),
        ([1.0, 1.0], np.inf, {}, "positive integer"),
        ([1.0, 1.0], True, {}, "positive integer"),
        ([1.0, 1.0], 11, {"max_horizon": 10}, "above this server's maximum of 10"),
    ],
)
def test_bad_commands_say_what_is_wrong(desired: list[float], horizon: float, options: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        Command.validated(desired, horizon, 2, **options)


def test_the_largest_values_stay_finite_in_float32() -> None:
    command = Command.validated([MAX_COMMAND_VALUE, -MAX_COMMAND_VALUE], 10, 2, max_horizon=10)
    assert np.all(np.isfinite(command.desired_return)) and command.desired_horizon == 10
