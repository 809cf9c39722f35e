"""The command-to-outcome map for the server: a request resolved to a grid, rolled out in one
rollout slot, its cells handed to the event loop as their episodes end, and complete maps cached.

The grid and its rollouts are agent/outcome_map.py's; this module adds what serving needs: the
defaults a request leaves open (the axes from the front, the held values from a front point),
the server's limits, a bounded cache keyed by the checkpoint's weights and the grid's commands,
and the queue a streamed response reads.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from collections import OrderedDict
from collections.abc import Hashable
from contextlib import suppress
from dataclasses import dataclass, field

import numpy as np

from agent.checkpoint import Checkpoint
from agent.outcome_map import MapCell, MapGrid, build_grid, default_axis, roll_out_grid

logger = logging.getLogger(__name__)

CACHE_MAPS = 32
"""Complete maps kept (least recently used dropped first)."""


@dataclass(frozen=True)
class GridRequest:
    """What a map request asks for, with its optional parts still open (None)."""

    x_objective: int
    y_objective: int
    columns: int
    rows: int
    x_range: tuple[float, float] | None
    y_range: tuple[float, float] | None
    held_point: int
    held_return: tuple[float, ...] | None
    desired_horizon: int | None


def resolve_grid(checkpoint: Checkpoint, request: GridRequest, max_cells: int, max_horizon: int) -> MapGrid:
    """The grid a request means for this checkpoint; ValueError saying what is wrong."""
    dims = checkpoint.meta.spaces.reward_dim
    if dims < 2:
        raise ValueError(f"an outcome map spans two objectives; {checkpoint.meta.env.id} has {dims}")
    cells = request.columns * request.rows
    if cells > max_cells:
        raise ValueError(
            f"a {request.columns} x {request.rows} map has {cells} cells; this server's maximum is {max_cells}"
        )
    if request.desired_horizon is not None and request.desired_horizon > max_horizon:
        raise ValueError(f"desired_horizon {request.desired_horizon} is above this server's maximum of {max_horizon}")
    points = checkpoint.front.points
    if not points:
        raise ValueError("the checkpoint's front has no points to place a map around")
    desired = np.array([p.desired_return for p in points], dtype=np.float64)
    achieved = np.array([p.achieved_return for p in points], dtype=np.float64)
    horizons = np.array([p.desired_horizon for p in points], dtype=np.float64)
    for name, objective in (("x_objective", request.x_objective), ("y_objective", request.y_objective)):
        if objective >= dims:
            raise ValueError(f"{name} {objective} is not an objective of {checkpoint.meta.env.id} (0 to {dims - 1})")
    if request.held_return is not None:
        held = np.asarray(request.held_return, dtype=np.float64)
        if held.shape != (dims,):
            raise ValueError(f"held_return needs {dims} values, one per objective, got {held.size}")
    elif request.held_point < len(points):
        held = desired[request.held_point]
    else:
        raise ValueError(f"held_point {request.held_point} is not a front point (0 to {len(points) - 1})")
    max_return = np.asarray(checkpoint.policy.max_return, dtype=np.float64)
    x_range = request.x_range or default_axis(desired, achieved, request.x_objective, max_return)
    y_range = request.y_range or default_axis(desired, achieved, request.y_objective, max_return)
    return build_grid(
        desired,
        horizons,
        request.x_objective,
        request.y_objective,
        x_range,
        y_range,
        request.columns,
        request.rows,
        held,
        request.desired_horizon,
    )


def map_key(checkpoint_id: str, checkpoint: Checkpoint, grid: MapGrid, seed: int | None, max_steps: int) -> Hashable:
    """What a map's cells depend on: the weights, the commands, the seed and the step limit."""
    return (
        checkpoint_id,
        checkpoint.meta.weights_sha256,
        grid.x_objective,
        grid.y_objective,
        grid.columns,
        grid.desired_returns.tobytes(),
        grid.desired_horizons.tobytes(),
        seed,
        max_steps,
    )


class MapCache:
    """Complete maps' cells by `map_key`, at most `capacity` of them (thread-safe)."""

    def __init__(self, capacity: int = CACHE_MAPS) -> None:
        self.capacity = capacity
        self._maps: OrderedDict[Hashable, list[MapCell]] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: Hashable) -> list[MapCell] | None:
        with self._lock:
            cells = self._maps.get(key)
            if cells is not None:
                self._maps.move_to_end(key)
            return cells

    def put(self, key: Hashable, cells: list[MapCell]) -> None:
        with self._lock:
            self._maps[key] = cells
            self._maps.move_to_end(key)
            while len(self._maps) > self.capacity:
                self._maps.popitem(last=False)

    def __len__(self) -> int:
        with self._lock:
            return len(self._maps)


END = object()
"""Put on a map's queue after its last cell (or its error)."""


@dataclass
class MapJob:
    """One map being rolled out in a worker thread; its cells (then an exception or `END`) arrive
    on `queue`, on the event loop's side. Setting `stop` ends the rollouts at the next step."""

    checkpoint: Checkpoint
    grid: MapGrid
    seed: int | None
    max_steps: int
    key: Hashable
    cache: MapCache
    loop: asyncio.AbstractEventLoop
    time_limit: str = "the server's time limit"
    queue: asyncio.Queue[object] = field(default_factory=asyncio.Queue)
    stop: threading.Event = field(default_factory=threading.Event)
    timed_out: bool = False

    def time_out(self) -> None:
        """The wall-clock limit passed: stop, and say so instead of caching a partial map."""
        self.timed_out = True
        self.stop.set()

    def _put(self, item: object) -> None:
        with suppress(RuntimeError):  # the loop has closed: nobody is reading any more
            self.loop.call_soon_threadsafe(self.queue.put_nowait, item)

    def run(self) -> None:
        """Roll the grid out (in a rollout slot's thread); a complete map goes into the cache."""
        cells: list[MapCell] = []
        try:
            policy, make_env = self.checkpoint.policy, self.checkpoint.make_env
            for cell in roll_out_grid(policy, make_env, self.grid, self.seed, self.max_steps, self.stop):
                cells.append(cell)
                self._put(cell)
            if len(cells) == self.grid.cells:
                self.cache.put(self.key, cells)
            elif self.timed_out:
                self._put(TimeoutError(f"stopped after {len(cells)} of {self.grid.cells} cells: {self.time_limit}"))
        except Exception as exc:  # the environment or policy raised: the stream says so
            logger.exception("an outcome map of %s failed", self.checkpoint.meta.env.id)
            self._put(exc)
        finally:
            self._put(END)
