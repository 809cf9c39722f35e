"""What a run looks like from the API: the store's record merged with what the launcher knows.

A run started here but whose trainer has not yet written its row is "starting"; a run the
launcher manages can be stopped. The checkpoint is named by its registry id, and only when it lies
in this server's checkpoints folder (a path never leaves the server: a run's error, which quotes
trainers' messages and log lines, has every absolute path cut to its last component).
"""

from __future__ import annotations

import re
from pathlib import Path

from agent.store import MetricRow, RunRecord
from server.errors import RunNotFoundError
from server.launcher import ManagedRun
from server.registry import ID_PATTERN
from server.schemas import MetricPoint, RunStatus, RunSummary
from server.services import Services
from server.settings import Settings

_STORE_STATUSES: tuple[RunStatus, ...] = ("running", "finished", "failed", "stopped", "lost")
# An absolute path (POSIX, or a Windows drive's) up to its last component, which is kept.
_ABSOLUTE_PATH = re.compile(r"(?<![\w.~/:-])(?:[A-Za-z]:)?[/\\](?:[^\s'\"/\\:,;()\[\]<>]+[/\\])+")


def without_paths(text: str | None) -> str | None:
    """`text` with every absolute path cut to its last component (`/srv/runs/store.sqlite` ->
    `store.sqlite`): errors quote trainers' messages and logs, and the server's paths stay in it."""
    return None if text is None else _ABSOLUTE_PATH.sub("", text)


def checkpoint_id(settings: Settings, checkpoint: str | None) -> str | None:
    """The registry id of a checkpoint path, if it is a folder directly in checkpoints_dir."""
    if not checkpoint:
        return None
    path = Path(checkpoint)
    try:
        inside = path.resolve().parent == settings.checkpoints_dir.resolve()
    except OSError:
        return None
    return path.name if inside and ID_PATTERN.fullmatch(path.name) else None


def _status(value: str) -> RunStatus:
    for status in _STORE_STATUSES:
        if value == status:
            return status
    return "failed"  # a status this server does not know: not running, and not a success


def summarize(settings: Settings, record: RunRecord | None, managed: ManagedRun | None) -> RunSummary:
    """One run's summary from its store record and/or its managed process (at least one is given)."""
    stop_requested = managed is not None and managed.stop_requested
    is_managed = managed is not None and managed.alive
    if record is None:
        assert managed is not None
        return RunSummary(
            id=managed.id,
            env=managed.env,
            status="starting",
            started=managed.started,
            steps=managed.steps,
            seed=managed.seed,
            managed=is_managed,
            stop_requested=stop_requested,
        )
    steps, seed = record.config.get("total_timesteps"), record.config.get("seed")
    status = _status(record.status)
    return RunSummary(
        id=record.id,
        env=record.env,
        status=status,
        started=record.started,
        finished=record.finished,
        steps=steps if isinstance(steps, int) else None,
        seed=seed if isinstance(seed, int) else None,
        checkpoint_id=checkpoint_id(settings, record.checkpoint),
        sweep=record.sweep,
        error=without_paths(record.error),
        managed=is_managed and status == "running",
        stop_requested=stop_requested,
    )


def find_run(services: Services, run_id: str) -> tuple[RunRecord | None, ManagedRun | None]:
    """The run's record and managed process (reaping first); raises RunNotFoundError if neither exists."""
    managed = services.launcher.get(run_id)
    record = services.store.get_run(run_id)
    if record is None and managed is None:
        raise RunNotFoundError(run_id)
    return record, managed


def run_summary(services: Services, run_id: str) -> RunSummary:
    record, managed = find_run(services, run_id)
    return summarize(services.settings, record, managed)


def list_summaries(services: Services) -> list[RunSummary]:
    """Every run, newest first: the store's, plus managed runs that have not written a row yet."""
    managed = {run.id: run for run in services.launcher.runs()}
    records = services.store.list_runs()
    known = {record.id for record in records}
    starting = [summarize(services.settings, None, run) for run in managed.values() if run.id not in known]
    stored = [summarize(services.settings, record, managed.get(record.id)) for record in records]
    return sorted(starting, key=lambda run: run.started or 0.0, reverse=True) + stored


def metric_point(row: MetricRow) -> MetricPoint:
    return MetricPoint(id=row.id, step=row.step, name=row.name, value=row.value, time=row.time)
