"""The command-to-outcome map: a grid of commands rolled out once each, streamed as NDJSON.

The cells run in one rollout slot (bounded like every rollout: 429 when none is free), batched in
lock-step through agent.rollout.rollout_batch, and arrive as their episodes end; a client that
leaves stops the rollouts, and so does the wall-clock limit of every streamed rollout
(`limits.max_rollout_seconds`, then a `map_error`). Complete maps are cached per checkpoint
weights and grid, so asking again (or sharing the link) answers at once. The messages are server/protocol.py's `map`,
`map_cells`, `map_done` and `map_error`.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator

import anyio
from fastapi import APIRouter, FastAPI, HTTPException, Request
from fastapi.responses import StreamingResponse

from agent.evaluation import FIDELITY_TOLERANCE
from agent.outcome_map import MapCell as GridCell
from agent.outcome_map import MapGrid
from server.deps import Authorized, RegistryDep, RunnerDep, SettingsDep
from server.errors import error_responses
from server.jsonsafe import finite_list
from server.outcome_maps import END, GridRequest, MapCache, MapJob, map_key, resolve_grid
from server.protocol import (
    MAX_MAP_CELLS,
    MapCell,
    MapCellsMessage,
    MapDoneMessage,
    MapErrorMessage,
    MapMessage,
    OutcomeMapRequest,
)
from server.routers.checkpoints import CheckpointId

router = APIRouter(tags=["outcome map"])

NDJSON = "application/x-ndjson"
DISCONNECT_POLL = 0.25  # seconds


def map_cache(app: FastAPI) -> MapCache:
    """The app's cache of complete maps (made on first use)."""
    cache = getattr(app.state, "outcome_maps", None)
    if cache is None:
        cache = app.state.outcome_maps = MapCache()
    return cache


def _grid_request(request: OutcomeMapRequest) -> GridRequest:
    return GridRequest(
        x_objective=request.x_objective,
        y_objective=request.y_objective,
        columns=request.columns,
        rows=request.rows,
        x_range=None if request.x_range is None else (request.x_range[0], request.x_range[1]),
        y_range=None if request.y_range is None else (request.y_range[0], request.y_range[1]),
        held_point=request.held_point,
        held_return=None if request.held_return is None else tuple(request.held_return),
        desired_horizon=request.desired_horizon,
    )


def _cell(grid: MapGrid, cell: GridCell) -> MapCell:
    return MapCell(
        index=cell.index,
        column=cell.index % grid.columns,
        row=cell.index // grid.columns,
        desired_return=finite_list(cell.desired_return),
        desired_horizon=cell.desired_horizon,
        achieved_return=finite_list(cell.achieved_return),
        length=cell.length,
        shortfall=cell.shortfall,
    )


def _line(message: MapMessage | MapCellsMessage | MapDoneMessage | MapErrorMessage) -> str:
    return message.model_dump_json() + "\n"


async def _cached_lines(head: MapMessage, grid: MapGrid, cells: list[GridCell]) -> AsyncIterator[str]:
    yield _line(head)
    yield _line(MapCellsMessage(cells=[_cell(grid, c) for c in cells], finished=len(cells)))
    yield _line(MapDoneMessage(cells=len(cells), seconds=0.0, cached=True))


async def _live_lines(
    head: MapMessage, job: MapJob, timer: asyncio.TimerHandle, request: Request
) -> AsyncIterator[str]:
    """The map's lines as its cells arrive: whatever is queued goes out as one `map_cells`. While
    no cell ends (long episodes) the client is checked every `DISCONNECT_POLL` seconds: a send is
    what would otherwise notice that it left."""
    started = time.perf_counter()
    finished = 0
    try:
        yield _line(head)
        while True:
            try:
                batch = [await asyncio.wait_for(job.queue.get(), DISCONNECT_POLL)]
            except TimeoutError:
                if await request.is_disconnected():
                    return
                continue
            while not job.queue.empty():
                batch.append(job.queue.get_nowait())
            cells = [item for item in batch if isinstance(item, GridCell)]
            if cells:
                finished += len(cells)
                yield _line(MapCellsMessage(cells=[_cell(job.grid, c) for c in cells], finished=finished))
            failure = next((item for item in batch if isinstance(item, Exception)), None)
            if failure is not None:
                yield _line(MapErrorMessage(message=f"the rollouts failed: {type(failure).__name__}: {failure}"))
                return
            if any(item is END for item in batch):
                break
        yield _line(MapDoneMessage(cells=finished, seconds=time.perf_counter() - started, cached=False))
    finally:
        timer.cancel()
        job.stop.set()  # the client left (or the map is complete): nothing more to roll out


@router.post(
    "/api/checkpoints/{checkpoint_id}/outcome-map",
    summary="A grid of commands rolled out once each (streamed)",
    response_class=StreamingResponse,
    dependencies=[Authorized],
    responses={
        200: {"content": {NDJSON: {}}, "description": "one JSON message a line: map, map_cells..., map_done"},
        **error_responses(401, 403, 404, 409, 422, 429),
    },
)
async def outcome_map(
    checkpoint_id: CheckpointId,
    body: OutcomeMapRequest,
    request: Request,
    registry: RegistryDep,
    runner: RunnerDep,
    settings: SettingsDep,
) -> StreamingResponse:
    """Roll out `columns` x `rows` commands (at most `limits.max_map_cells`): `x_objective` and
    `y_objective` spanned over their ranges, the other objectives held, each cell's horizon the
    nearest front command's unless `desired_horizon` is given; each cell scored by its worst
    normalised shortfall on the ranges of the front's commands (pcn eval's fidelity)."""
    checkpoint = await anyio.to_thread.run_sync(registry.load, checkpoint_id)
    try:
        grid = resolve_grid(checkpoint, _grid_request(body), MAX_MAP_CELLS, settings.max_horizon)
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from None
    key = map_key(checkpoint_id, checkpoint, grid, body.seed, settings.max_rollout_steps)
    cache = map_cache(request.app)
    cached = cache.get(key)

    def head(is_cached: bool) -> MapMessage:
        return MapMessage(
            checkpoint=checkpoint_id,
            x_objective=grid.x_objective,
            y_objective=grid.y_objective,
            x_values=finite_list(grid.x_values),
            y_values=finite_list(grid.y_values),
            held_return=finite_list(grid.desired_returns[0]),
            value_range=finite_list(grid.value_range),
            tolerance=FIDELITY_TOLERANCE,
            cells=grid.cells,
            cached=is_cached,
        )

    headers = {"Cache-Control": "no-store", "X-Accel-Buffering": "no"}
    if cached is not None:
        return StreamingResponse(_cached_lines(head(True), grid, cached), media_type=NDJSON, headers=headers)
    loop = asyncio.get_running_loop()
    limit = f"limits.max_rollout_seconds is {settings.max_rollout_seconds:g} s"
    job = MapJob(checkpoint, grid, body.seed, settings.max_rollout_steps, key, cache, loop, limit)
    runner.submit(job.run)  # RolloutBusyError: 429
    timer = loop.call_later(settings.max_rollout_seconds, job.time_out)
    return StreamingResponse(_live_lines(head(False), job, timer, request), media_type=NDJSON, headers=headers)
