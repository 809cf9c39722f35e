"""Read-only access to the run store for the server, tolerant of a store that does not exist yet.

A fresh install has no run store until the first `pcn train`; the server then lists no runs
instead of failing (likewise for the moment between a trainer creating the file and its tables).
A file that is not a readable SQLite store raises `StoreUnavailableError` (503), so a corrupt
store breaks the runs endpoints with a message, not the server.

A "running" run whose writer (the trainer or sweep driver that created it) is gone, on this host,
is marked "lost" as it is read (`RunStore.mark_lost`): a trainer killed with -9 cannot record its
end, and its run would otherwise stay "running" forever, its event stream open and stop refused.
"""

from __future__ import annotations

import logging
import sqlite3
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import TypeVar

from agent.store import FrontRow, MetricRow, RunRecord, RunStore, writer_alive

T = TypeVar("T")

logger = logging.getLogger(__name__)


class StoreUnavailableError(RuntimeError):
    """The run store exists but cannot be read."""


class StoreReader:
    """The server's reading side of one run-store file (thread-safe: each call opens a connection)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    def _read(self, query: Callable[[RunStore], T], empty: T) -> T:
        if not self.path.exists():
            return empty
        try:
            return query(RunStore(self.path, create=False))
        except sqlite3.OperationalError as exc:
            if str(exc).startswith("no such table"):  # a trainer has created the file, not yet its tables
                return empty
            raise StoreUnavailableError(f"the run store cannot be read: {exc}") from None
        except (sqlite3.Error, ValueError) as exc:  # ValueError: unreadable JSON in a row
            raise StoreUnavailableError(f"the run store cannot be read: {exc}") from None

    def list_runs(self) -> list[RunRecord]:
        none: list[RunRecord] = []
        return [self._check_writer(record) for record in self._read(lambda store: store.list_runs(), none)]

    def get_run(self, run_id: str) -> RunRecord | None:
        record = self._read(lambda store: store.get_run(run_id), None)
        return None if record is None else self._check_writer(record)

    def _check_writer(self, record: RunRecord) -> RunRecord:
        """The record, marked lost first if it is "running" and its writer is gone."""
        if record.status != "running" or writer_alive(record) is not False:
            return record
        reason = f"lost: its writer (process {record.writer_pid}) ended without recording the run's end"
        try:
            RunStore(self.path, create=False).mark_lost(record.id, reason)
            updated = RunStore(self.path, create=False).get_run(record.id)
        except sqlite3.Error as exc:  # a read-only store: report it lost all the same
            logger.warning("cannot mark run %s lost in %s: %s", record.id, self.path.name, exc)
            updated = None
        if updated is None or updated.status == "running":
            return replace(record, status="lost", error=reason)
        logger.info("run %s: %s", record.id, reason)
        return updated

    def metrics(self, run_id: str, after_id: int = 0, limit: int | None = None) -> list[MetricRow]:
        return self._read(lambda store: store.metrics(run_id, after_id, limit), [])

    def fronts(self, run_id: str, after_id: int = 0, limit: int | None = None) -> list[FrontRow]:
        none: list[FrontRow] = []
        rows = self._read(lambda store: store.fronts(run_id, after_id), none)
        return rows if limit is None else rows[:limit]
