"""Live training metrics as server-sent events, resumable with Last-Event-ID.

The stream tails the run store. Every event's id is the cursor after it, `m<metric row id>-f<front
row id>`: the store's autoincrement ids, so a client that reconnects with the last id it saw gets
exactly the rows it has not seen, none twice. Events:

- `status` (data: RunSummary): first, and whenever the run's status changes;
- `metrics` (data: RunMetrics): new metric rows, in row order, in batches;
- `front` (data: FrontSnapshot): a front the trainer evaluated;
- `end` (data: RunSummary): the run has ended and every row has been sent; the stream closes.

The status is read before the rows on each poll: the trainer writes its last rows before it marks
the run ended, so rows read after seeing an ended status are all there are.
"""

from __future__ import annotations

import logging
import re
from collections.abc import AsyncIterator
from dataclasses import dataclass, replace

import anyio
from fastapi.sse import ServerSentEvent

from server.errors import RunNotFoundError
from server.jsonsafe import finite_json
from server.run_views import metric_point, run_summary
from server.schemas import FrontSnapshot, RunMetrics
from server.services import Services
from server.store_reader import StoreUnavailableError

logger = logging.getLogger(__name__)

BATCH_ROWS = 1000
RETRY_MS = 2000
_CURSOR = re.compile(r"^m(\d{1,18})-f(\d{1,18})$")


@dataclass(frozen=True)
class Cursor:
    """The last metric and front row ids a client has seen."""

    metric: int = 0
    front: int = 0

    def encode(self) -> str:
        return f"m{self.metric}-f{self.front}"

    @classmethod
    def parse(cls, text: str | None) -> Cursor:
        """A cursor from a Last-Event-ID value (empty or None: the beginning); ValueError if malformed."""
        if not text:
            return cls()
        match = _CURSOR.fullmatch(text.strip())
        if match is None:
            raise ValueError(f"Last-Event-ID must look like m<metric id>-f<front id> (e.g. m120-f3), got {text!r}")
        return cls(int(match[1]), int(match[2]))


async def run_events(services: Services, run_id: str, cursor: Cursor) -> AsyncIterator[ServerSentEvent]:
    """Events of one run from `cursor` on, until the run has ended."""
    last_status = None
    first = True
    while True:
        try:
            summary = await anyio.to_thread.run_sync(run_summary, services, run_id)
            metrics = await anyio.to_thread.run_sync(services.store.metrics, run_id, cursor.metric, BATCH_ROWS)
            fronts = await anyio.to_thread.run_sync(services.store.fronts, run_id, cursor.front, BATCH_ROWS)
        except (RunNotFoundError, StoreUnavailableError) as exc:
            logger.warning("events of run %s: %s", run_id, exc)
            yield ServerSentEvent(event="error", data={"detail": str(exc)}, id=cursor.encode())
            return
        if summary.status != last_status:
            last_status = summary.status
            yield ServerSentEvent(event="status", data=summary, id=cursor.encode(), retry=RETRY_MS if first else None)
            first = False
        if metrics:
            cursor = replace(cursor, metric=metrics[-1].id)
            data = RunMetrics(run_id=run_id, metrics=[metric_point(row) for row in metrics], next_after=cursor.metric)
            yield ServerSentEvent(event="metrics", data=data, id=cursor.encode())
        for row in fronts:
            cursor = replace(cursor, front=row.id)
            snapshot = FrontSnapshot(id=row.id, step=row.step, time=row.time, points=finite_json(row.points))
            yield ServerSentEvent(event="front", data=snapshot, id=cursor.encode())
        if len(metrics) == BATCH_ROWS or len(fronts) == BATCH_ROWS:
            continue  # more rows are waiting: send them before ending or sleeping
        if summary.status not in ("starting", "running"):
            yield ServerSentEvent(event="end", data=summary, id=cursor.encode())
            return
        await anyio.sleep(services.settings.sse_poll_seconds)
