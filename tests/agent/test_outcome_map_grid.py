"""The command-to-outcome map's grid and its lock-step rollouts (agent/outcome_map.py); named apart from
tests/e2e/test_outcome_map.py, since tests/ has no packages and one basename would clash."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agent.checkpoint import load_checkpoint
from agent.evaluation import command_shortfall, objective_range, run_episode
from agent.outcome_map import build_grid, default_axis, roll_out_grid


def front_arrays(checkpoint: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    points = checkpoint.front.points
    desired = np.array([p.desired_return for p in points])
    achieved = np.array([p.achieved_return for p in points])
    horizons = np.array([p.desired_horizon for p in points])
    return desired, achieved, horizons


def test_the_grid_spans_the_ranges_row_by_row_with_the_nearest_front_horizon() -> None:
    front = np.array([[-1.0, 1.0], [-3.0, 4.0], [-6.0, 6.0]])
    grid = build_grid(front, np.array([1, 3, 6]), 0, 1, (-6.0, -1.0), (1.0, 6.0), 3, 2, np.zeros(2))
    assert (grid.columns, grid.rows, grid.cells) == (3, 2, 6)
    np.testing.assert_array_equal(grid.x_values, [-6.0, -3.5, -1.0])
    np.testing.assert_array_equal(grid.desired_returns[:, 0], [-6.0, -3.5, -1.0] * 2)
    np.testing.assert_array_equal(grid.desired_returns[:, 1], [1.0, 1.0, 1.0, 6.0, 6.0, 6.0])
    gaps = ((grid.desired_returns[:, None, :] - front[None]) / np.array([5.0, 5.0])) ** 2
    expected = np.array([1, 3, 6])[np.argmin(gaps.sum(axis=2), axis=1)]
    np.testing.assert_array_equal(grid.desired_horizons, expected)
    np.testing.assert_array_equal(grid.value_range, objective_range(front))
    fixed = build_grid(front, np.array([1, 3, 6]), 1, 0, (0.0, 6.0), (-6.0, 0.0), 2, 2, np.zeros(2), horizon=4)
    assert set(fixed.desired_horizons) == {4}
    np.testing.assert_array_equal(fixed.desired_returns[:, 1], [0.0, 6.0, 0.0, 6.0])  # x is objective 1 here


def test_held_objectives_keep_their_values() -> None:
    front = np.array([[0.0, 1.0, -2.0, 5.0], [10.0, 3.0, -1.0, 2.0]])
    grid = build_grid(front, np.array([50, 80]), 1, 3, (0.0, 4.0), (1.0, 6.0), 4, 3, np.array([7.0, 0.0, -1.5, 0.0]))
    assert np.all(grid.desired_returns[:, 0] == 7.0) and np.all(grid.desired_returns[:, 2] == -1.5)
    assert grid.cells == 12


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"x_objective": 2}, "x_objective 2 is not an objective"),
        ({"y_objective": 0}, "two different objectives"),
        ({"x_range": (1.0, 1.0)}, "x_range must be"),
        ({"y_range": (0.0, float("nan"))}, "y_range must be"),
        ({"columns": 1}, "at least 2 columns"),
        ({"held_return": np.array([0.0])}, "held_return needs 2"),
        ({"held_return": np.array([0.0, np.inf])}, "held_return needs 2 finite"),
    ],
)
def test_a_grid_that_cannot_be_built_says_why(change: dict, message: str) -> None:
    arguments = {
        "front_desired": np.array([[-1.0, 1.0], [-3.0, 4.0]]),
        "front_horizons": np.array([1, 3]),
        "x_objective": 0,
        "y_objective": 1,
        "x_range": (-6.0, -1.0),
        "y_range": (1.0, 6.0),
        "columns": 3,
        "rows": 3,
        "held_return": np.zeros(2),
        **change,
    }
    with pytest.raises(ValueError, match=message):
        build_grid(**arguments)


def test_default_axis_pads_the_front_and_stops_at_max_return() -> None:
    desired = np.array([[-5.0, 1.0], [-1.0, 5.0]])
    achieved = np.array([[-5.0, 0.5], [-1.0, 4.5]])
    assert default_axis(desired, achieved, 0) == pytest.approx((-5.4, -0.6))
    assert default_axis(desired, achieved, 1, np.array([0.0, 5.0])) == pytest.approx((0.05, 5.0))


def test_each_cell_is_the_rollout_of_its_command(ccdst_checkpoint: Path) -> None:
    checkpoint = load_checkpoint(ccdst_checkpoint)
    desired, achieved, horizons = front_arrays(checkpoint)
    x_range = default_axis(desired, achieved, 0, checkpoint.policy.max_return)
    y_range = default_axis(desired, achieved, 1, checkpoint.policy.max_return)
    grid = build_grid(desired, horizons, 0, 1, x_range, y_range, 5, 4, desired[0])
    cells = list(roll_out_grid(checkpoint.policy, checkpoint.make_env, grid, seed=0, max_steps=50))
    assert sorted(c.index for c in cells) == list(range(20))
    assert [c.length for c in cells] == sorted(c.length for c in cells)  # as they end
    env = checkpoint.make_env()
    for cell in cells:
        expected, length = run_episode(checkpoint.policy, env, cell.desired_return, cell.desired_horizon, 0, 50)
        np.testing.assert_array_equal(cell.achieved_return, expected)
        assert cell.length == length
        worst = command_shortfall(cell.desired_return, expected, objective_range(desired)).max()
        assert cell.shortfall == pytest.approx(worst)
    assert any(c.shortfall > 0 for c in cells)


def test_only_the_cells_asked_for_and_a_stop_ends_them(ccdst_checkpoint: Path) -> None:
    checkpoint = load_checkpoint(ccdst_checkpoint)
    desired, _, horizons = front_arrays(checkpoint)
    grid = build_grid(desired, horizons, 0, 1, (-6.0, -1.0), (0.0, 6.0), 3, 3, desired[0], horizon=6)
    some = list(roll_out_grid(checkpoint.policy, checkpoint.make_env, grid, 0, cells=[8, 2]))
    assert sorted(c.index for c in some) == [2, 8]
    stop = threading.Event()
    stop.set()
    assert list(roll_out_grid(checkpoint.policy, checkpoint.make_env, grid, 0, stop=stop)) == []


def test_a_stop_while_the_environments_start_ends_the_map_before_the_rest_start(ccdst_checkpoint: Path) -> None:
    """Making and resetting hundreds of environments takes seconds (900 lander cells: about 2.5 s
    on a loaded machine), so a client that leaves at once must not wait for them all to start."""
    import gymnasium as gym

    checkpoint = load_checkpoint(ccdst_checkpoint)
    desired, _, horizons = front_arrays(checkpoint)
    grid = build_grid(desired, horizons, 0, 1, (-6.0, -1.0), (0.0, 6.0), 3, 3, desired[0], horizon=6)

    def run(stop_when_made: int | None, stop_at_reset: int | None) -> tuple[int, dict[str, int]]:
        counts = {"made": 0, "reset": 0, "step": 0}
        stop = threading.Event()

        class Counting(gym.Wrapper):
            def reset(self, **kwargs: Any) -> Any:
                counts["reset"] += 1
                if counts["reset"] == stop_at_reset:
                    stop.set()  # as the server's event loop would, from its own thread
                return super().reset(**kwargs)

            def step(self, action: Any) -> Any:
                counts["step"] += 1
                return super().step(action)

        def make() -> gym.Env:
            counts["made"] += 1
            if counts["made"] == stop_when_made:
                stop.set()
            return Counting(checkpoint.make_env())

        cells = list(roll_out_grid(checkpoint.policy, make, grid, 0, stop=stop))
        return len(cells), counts

    # stopped during the resets: no further reset, no step
    assert run(None, 4) == (0, {"made": 9, "reset": 4, "step": 0})
    # stopped while the environments are made: none is reset
    assert run(3, None) == (0, {"made": 3, "reset": 0, "step": 0})
    # not stopped, the same grid runs every cell
    finished, counts = run(None, None)
    assert finished == 9 and counts["reset"] == 9 and counts["step"] >= 9
