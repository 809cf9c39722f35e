"""Training runs: the run store's runs, their metrics and live events; start and stop runs."""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Depends, Header, HTTPException, Path, Query
from fastapi.sse import EventSourceResponse, ServerSentEvent

from agent.config import PRESETS, preset_config
from server.deps import Authorized, LauncherDep, ServicesDep, SettingsDep, StoreDep
from server.errors import error_responses
from server.events import Cursor, run_events
from server.jsonsafe import finite_json
from server.launcher import RunNotRunningError
from server.run_views import find_run, list_summaries, metric_point, run_summary, summarize
from server.schemas import Preset, RunDetail, RunMetrics, RunSummary, StartRunRequest

router = APIRouter(tags=["runs"])

RunId = Annotated[str, Path(min_length=1, max_length=200, description="the run's id in the store")]


@router.get("/api/presets", summary="Presets a run can be started from")
def list_presets() -> list[Preset]:
    presets = [preset_config(env) for env in sorted(PRESETS)]
    return [
        Preset(env=config.env_id, steps=config.total_timesteps, config=finite_json(config.to_dict()))
        for config in presets
    ]


@router.get("/api/runs", summary="List runs", responses=error_responses(503))
def list_runs(services: ServicesDep) -> list[RunSummary]:
    """Every run in the store (newest first), and runs this server started that have not begun yet."""
    return list_summaries(services)


@router.post(
    "/api/runs",
    summary="Start a training run",
    status_code=202,
    dependencies=[Authorized],
    responses=error_responses(401, 403, 422, 429, 503),
)
def start_run(
    request: StartRunRequest, services: ServicesDep, settings: SettingsDep, launcher: LauncherDep
) -> RunSummary:
    """Spawn `pcn train` from a preset; its checkpoint appears in the checkpoint list as
    `<run id>` when it ends. At most `max_training_runs` at once (429 past that)."""
    if request.steps > settings.max_training_steps:
        raise HTTPException(
            422, f"steps {request.steps} is above this server's maximum of {settings.max_training_steps}"
        )
    run = launcher.start(request.env, request.steps, request.seed)
    return summarize(settings, services.store.get_run(run.id), run)


@router.get("/api/runs/{run_id}", summary="One run", responses=error_responses(404, 422, 503))
def get_run(run_id: RunId, services: ServicesDep, store: StoreDep) -> RunDetail:
    """The run's summary, configuration and the latest value of each metric."""
    record, managed = find_run(services, run_id)
    summary = summarize(services.settings, record, managed)
    latest = {row.name: metric_point(row) for row in store.metrics(run_id)} if record else {}
    config = finite_json(record.config) if record else {}
    return RunDetail(**summary.model_dump(), config=config, latest=latest)


@router.get("/api/runs/{run_id}/metrics", summary="A run's metrics", responses=error_responses(404, 422, 503))
def get_metrics(
    run_id: RunId,
    services: ServicesDep,
    after: Annotated[int, Query(ge=0, le=2**62, description="only rows with a larger id")] = 0,
    limit: Annotated[int, Query(ge=1, le=10_000)] = 5000,
) -> RunMetrics:
    """Metric rows in the order they were written; page with `after=next_after`."""
    find_run(services, run_id)
    rows = services.store.metrics(run_id, after, limit)
    return RunMetrics(
        run_id=run_id, metrics=[metric_point(row) for row in rows], next_after=rows[-1].id if rows else after
    )


def _existing_run(run_id: RunId, services: ServicesDep) -> str:
    find_run(services, run_id)  # 404 before the stream starts, not inside it
    return run_id


def _cursor(
    last_event_id: Annotated[str | None, Header(alias="Last-Event-ID", max_length=100)] = None,
    cursor: Annotated[
        str | None,
        Query(max_length=100, description="resume after this event id (for clients that cannot set Last-Event-ID)"),
    ] = None,
) -> Cursor:
    try:
        return Cursor.parse(last_event_id or cursor)
    except ValueError as exc:
        raise HTTPException(400, str(exc)) from None


@router.get(
    "/api/runs/{run_id}/events",
    summary="Live metrics (server-sent events)",
    response_class=EventSourceResponse,
    responses=error_responses(400, 404, 422, 503, streaming=True),
)
async def stream_events(
    run_id: Annotated[str, Depends(_existing_run)],
    cursor: Annotated[Cursor, Depends(_cursor)],
    services: ServicesDep,
) -> AsyncIterator[ServerSentEvent]:
    """Events `status`, `metrics`, `front` and a final `end`, each with id `m<metric>-f<front>`;
    reconnecting with Last-Event-ID resumes after it without duplicates."""
    async for event in run_events(services, run_id, cursor):
        yield event


@router.post(
    "/api/runs/{run_id}/stop",
    summary="Stop a run",
    status_code=202,
    dependencies=[Authorized],
    responses=error_responses(401, 403, 404, 409, 422, 503),
)
def stop_run(run_id: RunId, services: ServicesDep, launcher: LauncherDep) -> RunSummary:
    """SIGTERM the run's trainer: it finishes its iteration, saves its checkpoint and ends "stopped".
    Only runs this server started can be stopped (409 otherwise)."""
    if (status := run_summary(services, run_id).status) not in ("starting", "running"):
        raise RunNotRunningError(f"run {run_id!r} has already ended ({status})")
    launcher.stop(run_id)
    return run_summary(services, run_id)
