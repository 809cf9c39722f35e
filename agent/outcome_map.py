"""The command-to-outcome map: a grid of commands around a front, each rolled out once.

Two objectives span the grid (x across, y up); any others are held at fixed values (a front
point's command, say). Each cell's command is its grid point; its horizon is a fixed one or, by
default, the horizon of the front command nearest to the cell (distances measured on each
objective's range), since the policy learned which horizons go with which returns. Every cell is
rolled out once, all together in lock-step (`rollout.rollout_batch`, so each cell's episode is
the one `pcn eval` or Explore's player gives its command), and scored by
its worst normalised shortfall (`evaluation.worst_shortfalls`) on the ranges `pcn eval`'s
fidelity uses: the spread of the front's commands. A cell at or under `FIDELITY_TOLERANCE`
delivered its command in the fidelity sense.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from agent.evaluation import objective_range, worst_shortfalls
from agent.model import ActingPolicy
from agent.rollout import rollout_batch, validate_command

AXIS_MARGIN = 0.1
"""Share of the front's spread on an objective the default axis extends past it on each side."""


@dataclass(frozen=True)
class MapGrid:
    """The commands of a map. Cell `k` is column `k % columns` (x), row `k // columns` (y)."""

    x_objective: int
    y_objective: int
    x_values: np.ndarray
    y_values: np.ndarray
    desired_returns: np.ndarray
    """One command per cell, shape (cells, objectives)."""
    desired_horizons: np.ndarray
    """Whole steps, one per cell."""
    value_range: np.ndarray
    """Per objective, the scale shortfalls are measured on (the front's commands' spread)."""

    @property
    def columns(self) -> int:
        return int(self.x_values.size)

    @property
    def rows(self) -> int:
        return int(self.y_values.size)

    @property
    def cells(self) -> int:
        return int(self.desired_returns.shape[0])


@dataclass(frozen=True)
class MapCell:
    index: int
    desired_return: np.ndarray
    desired_horizon: int
    achieved_return: np.ndarray
    length: int
    shortfall: float
    """The cell's worst normalised shortfall over the objectives (0: delivered in full)."""


def default_axis(
    front_desired: np.ndarray, front_achieved: np.ndarray, objective: int, max_return: np.ndarray | None = None
) -> tuple[float, float]:
    """The front's extent on `objective` (commands and outcomes), `AXIS_MARGIN` wider each side,
    its top no higher than the policy's `max_return` there (it was never asked for more)."""
    values = np.concatenate([front_desired[:, objective], front_achieved[:, objective]])
    low, high = float(values.min()), float(values.max())
    pad = AXIS_MARGIN * (high - low) if high > low else max(abs(high), 1.0) * AXIS_MARGIN
    low, high = low - pad, high + pad
    if max_return is not None and np.isfinite(max_return[objective]) and max_return[objective] > low:
        high = min(high, float(max_return[objective]))
    return low, high


def build_grid(
    front_desired: np.ndarray,
    front_horizons: np.ndarray,
    x_objective: int,
    y_objective: int,
    x_range: tuple[float, float],
    y_range: tuple[float, float],
    columns: int,
    rows: int,
    held_return: np.ndarray,
    horizon: int | None = None,
) -> MapGrid:
    """The grid's commands: `columns` x `rows` evenly spaced values over the ranges (ends
    included), the other objectives at `held_return`'s values, each cell's horizon `horizon` or
    that of the nearest front command. ValueError for a grid that cannot be built."""
    front_desired = np.atleast_2d(np.asarray(front_desired, dtype=np.float64))
    dims = front_desired.shape[1]
    if front_desired.shape[0] == 0:
        raise ValueError("the checkpoint's front has no points to place a map around")
    for name, objective in (("x_objective", x_objective), ("y_objective", y_objective)):
        if not 0 <= objective < dims:
            raise ValueError(f"{name} {objective} is not an objective (0 to {dims - 1})")
    if x_objective == y_objective:
        raise ValueError("x_objective and y_objective must be two different objectives")
    for name, (low, high) in (("x_range", x_range), ("y_range", y_range)):
        if not (np.isfinite(low) and np.isfinite(high) and low < high):
            raise ValueError(f"{name} must be two finite numbers, the first below the second, got {[low, high]}")
    if columns < 2 or rows < 2:
        raise ValueError(f"a map needs at least 2 columns and 2 rows, got {columns} x {rows}")
    held = np.asarray(held_return, dtype=np.float64)
    if held.shape != (dims,) or not np.all(np.isfinite(held)):
        raise ValueError(f"held_return needs {dims} finite values, got {held.size}")
    x_values = np.linspace(x_range[0], x_range[1], columns)
    y_values = np.linspace(y_range[0], y_range[1], rows)
    desired = np.tile(held, (rows * columns, 1))
    desired[:, x_objective] = np.tile(x_values, rows)
    desired[:, y_objective] = np.repeat(y_values, columns)
    # float32, as the network reads them: the cell's command is exactly what a rollout is asked
    desired = desired.astype(np.float32).astype(np.float64)
    value_range = objective_range(front_desired)
    if horizon is not None:
        horizons = np.full(desired.shape[0], int(horizon))
    else:
        gaps = (desired[:, None, :] - front_desired[None, :, :]) / value_range
        nearest = np.argmin((gaps**2).sum(axis=2), axis=1)
        horizons = np.maximum(np.rint(np.asarray(front_horizons, dtype=np.float64)[nearest]), 1).astype(int)
    return MapGrid(x_objective, y_objective, x_values, y_values, desired, horizons, value_range)


def roll_out_grid(
    policy: ActingPolicy,
    make_env: Callable[[], gym.Env],
    grid: MapGrid,
    seed: int | None,
    max_steps: int | None = None,
    stop: threading.Event | None = None,
    cells: Sequence[int] | None = None,
) -> Iterator[MapCell]:
    """Roll every cell (or `cells`) out once from `seed`, in lock-step, one environment each;
    yield each cell as its episode ends. Setting `stop` ends the rollouts at the next step, or
    while the environments are still being made and reset."""
    indices = list(range(grid.cells)) if cells is None else list(cells)
    commands = [
        validate_command(grid.desired_returns[k], int(grid.desired_horizons[k]), policy.reward_dim) for k in indices
    ]
    envs: list[gym.Env] = []
    try:
        for _ in indices:
            if stop is not None and stop.is_set():
                return
            envs.append(make_env())
        steps = rollout_batch(policy, envs, commands, [seed] * len(indices), max_steps, stop)
        try:
            for records in steps:
                for position, record in records:
                    if record.done:
                        yield _cell(grid, indices[position], record.accrued_return, record.t + 1)
        finally:
            steps.close()
    finally:
        for env in envs:
            env.close()


def _cell(grid: MapGrid, k: int, accrued_return: np.ndarray, length: int) -> MapCell:
    desired = grid.desired_returns[k]
    achieved = np.asarray(accrued_return, dtype=np.float64)
    shortfall = float(worst_shortfalls(desired, achieved, grid.value_range)[0])
    return MapCell(k, desired, int(grid.desired_horizons[k]), achieved, length, shortfall)
