"""Read-only access to the run store for the server, tolerant of a store that does not exist yet.

A fresh install has no run store until the first `pcn train`; the server then lists no runs
instead of failing (likewise for the moment between a trainer creating the file and its tables).
A file that is not a readable SQLite store raises `StoreUnavailableError` (503), so a corrupt
store breaks the runs endpoints with a message, not the server.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

from agent.store import FrontRow, MetricRow, RunRecord, RunStore

T = TypeVar("T")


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
        return self._read(lambda store: store.list_runs(), [])

    def get_run(self, run_id: str) -> RunRecord | None:
        return self._read(lambda store: store.get_run(run_id), None)

    def metrics(self, run_id: str, after_id: int = 0, limit: int | None = None) -> list[MetricRow]:
        return self._read(lambda store: store.metrics(run_id, after_id, limit), [])

    def fronts(self, run_id: str, after_id: int = 0, limit: int | None = None) -> list[FrontRow]:
        none: list[FrontRow] = []
        rows = self._read(lambda store: store.fronts(run_id, after_id), none)
        return rows if limit is None else rows[:limit]
