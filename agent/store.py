"""The run store: one SQLite file (standard library, WAL mode) that trainers write and servers tail.

Tables: runs (id, env, config, status, started, finished, checkpoint, sweep, error, writer_pid,
writer_host, writer_start), metrics (id, run, step, name, value, time) and fronts (id, run, step,
points). The autoincrement ids of metrics and fronts are what the server uses as server-sent-event
ids, so a reconnect resumes exactly where it left off. Each call opens its own short-lived
connection: safe from any thread or process, and WAL lets readers tail while one writer appends.

A run records its writer: the process id, host name and process start time of whoever created
it (the trainer, or a sweep's driver). A reader on the same host that finds a "running" run whose
writer is gone (killed with -9, say: it could not record its end) marks it "lost" (`mark_lost`), so
no run stays "running" forever. Runs written by older versions, or on another host, carry no
usable writer and are left as they are.
"""

from __future__ import annotations

import json
import math
import os
import socket
import sqlite3
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

DEFAULT_STORE = Path("runs") / "store.sqlite"
RUN_STATUSES = ("running", "finished", "failed", "stopped", "lost")

SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id TEXT PRIMARY KEY,
    env TEXT NOT NULL,
    config TEXT NOT NULL,
    status TEXT NOT NULL,
    started REAL NOT NULL,
    finished REAL,
    checkpoint TEXT,
    sweep TEXT,
    error TEXT,
    writer_pid INTEGER,
    writer_host TEXT,
    writer_start TEXT
);
CREATE TABLE IF NOT EXISTS metrics (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    run TEXT NOT NULL REFERENCES runs(id),
    step INTEGER NOT NULL,
    name TEXT NOT NULL,
    value REAL,
    time REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS metrics_run ON metrics (run, id);
CREATE TABLE IF NOT EXISTS fronts (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    run TEXT NOT NULL REFERENCES runs(id),
    step INTEGER NOT NULL,
    points TEXT NOT NULL,
    time REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS fronts_run ON fronts (run, id);
"""
# Added after the first stores were written: added to a store that lacks them.
_WRITER_COLUMNS = {"writer_pid": "INTEGER", "writer_host": "TEXT", "writer_start": "TEXT"}


@dataclass
class RunRecord:
    id: str
    env: str
    config: dict[str, Any]
    status: str
    started: float
    finished: float | None
    checkpoint: str | None
    sweep: str | None
    error: str | None
    writer_pid: int | None = None
    writer_host: str | None = None
    writer_start: str | None = None
    """The writer's process start time (Linux: /proc/<pid>/stat's starttime), which tells a
    reused process id from the writer."""


@dataclass
class MetricRow:
    id: int
    step: int
    name: str
    value: float | None
    time: float


@dataclass
class FrontRow:
    id: int
    step: int
    points: list[dict[str, Any]]
    time: float


def process_start_time(pid: int) -> str | None:
    """A process's start time in clock ticks since boot (Linux), or None where it cannot be read."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rfind(")") + 2 :].split()  # after "pid (command name)", which may hold spaces
    return fields[19] if len(fields) > 19 else None


def writer_alive(record: RunRecord) -> bool | None:
    """Whether the process that writes `record` still runs: None when that cannot be told (no
    writer recorded, or another host's), else True or False."""
    if record.writer_pid is None or record.writer_host != socket.gethostname():
        return None
    if record.writer_start is not None and Path("/proc/self/stat").exists():
        return process_start_time(record.writer_pid) == record.writer_start
    try:
        os.kill(record.writer_pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True
    return True


def _finite_or_none(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


class RunStore:
    """Read and write access to one run-store file."""

    def __init__(self, path: str | Path, create: bool = True) -> None:
        self.path = Path(path)
        if create:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with self._connect() as conn:
                conn.execute("PRAGMA journal_mode=WAL")
                conn.executescript(SCHEMA)
                have = {row["name"] for row in conn.execute("PRAGMA table_info(runs)")}
                for column, kind in _WRITER_COLUMNS.items():
                    if column not in have:
                        try:
                            conn.execute(f"ALTER TABLE runs ADD COLUMN {column} {kind}")
                        except sqlite3.OperationalError as exc:  # another process added it meanwhile
                            if "duplicate column" not in str(exc):
                                raise
        elif not self.path.exists():
            raise FileNotFoundError(f"run store {self.path} does not exist")

    @contextmanager
    def _connect(self) -> Iterator[sqlite3.Connection]:
        conn = sqlite3.connect(self.path, timeout=30.0)
        try:
            conn.row_factory = sqlite3.Row
            with conn:
                yield conn
        finally:
            conn.close()

    # Writing (trainers, sweep drivers and the server's run launcher).
    def create_run(self, env: str, config: dict[str, Any], run_id: str | None = None, sweep: str | None = None) -> str:
        """A new "running" run, written by this process (whose id, host and start time are recorded)."""
        run_id = run_id or uuid.uuid4().hex[:12]
        pid = os.getpid()
        with self._connect() as conn:
            conn.execute(
                "INSERT INTO runs (id, env, config, status, started, sweep, writer_pid, writer_host, writer_start) "
                "VALUES (?, ?, ?, 'running', ?, ?, ?, ?, ?)",
                (
                    run_id,
                    env,
                    json.dumps(config),
                    time.time(),
                    sweep,
                    pid,
                    socket.gethostname(),
                    process_start_time(pid),
                ),
            )
        return run_id

    def mark_lost(self, run_id: str, reason: str) -> bool:
        """Mark a "running" run whose writer is gone as "lost"; True if this call changed it (a run
        that has meanwhile recorded its end is left alone)."""
        with self._connect() as conn:
            cursor = conn.execute(
                "UPDATE runs SET status = 'lost', finished = ?, error = ? WHERE id = ? AND status = 'running'",
                (time.time(), reason, run_id),
            )
        return cursor.rowcount > 0

    def finish_run(self, run_id: str, status: str, checkpoint: str | None = None, error: str | None = None) -> None:
        if status not in RUN_STATUSES:
            raise ValueError(f"status must be one of {RUN_STATUSES}")
        with self._connect() as conn:
            conn.execute(
                "UPDATE runs SET status = ?, finished = ?, checkpoint = COALESCE(?, checkpoint), error = ? "
                "WHERE id = ?",
                (status, time.time(), checkpoint, error, run_id),
            )

    def log_metrics(self, run_id: str, step: int, values: dict[str, float]) -> None:
        self.log_metrics_many(run_id, [(step, values)])

    def log_metrics_many(self, run_id: str, batches: list[tuple[int, dict[str, float]]]) -> None:
        """Several steps' metrics in one transaction (one connection, one commit)."""
        now = time.time()
        rows = [
            (run_id, int(step), name, _finite_or_none(v), now) for step, values in batches for name, v in values.items()
        ]
        with self._connect() as conn:
            conn.executemany("INSERT INTO metrics (run, step, name, value, time) VALUES (?, ?, ?, ?, ?)", rows)

    def log_front(self, run_id: str, step: int, points: list[dict[str, Any]]) -> None:
        with self._connect() as conn:
            conn.execute(
                "INSERT INTO fronts (run, step, points, time) VALUES (?, ?, ?, ?)",
                (run_id, int(step), json.dumps(points), time.time()),
            )

    # Reading (the server).
    def list_runs(self) -> list[RunRecord]:
        with self._connect() as conn:
            rows = conn.execute("SELECT * FROM runs ORDER BY started DESC").fetchall()
        return [self._run(row) for row in rows]

    def get_run(self, run_id: str) -> RunRecord | None:
        with self._connect() as conn:
            row = conn.execute("SELECT * FROM runs WHERE id = ?", (run_id,)).fetchone()
        return None if row is None else self._run(row)

    def metrics(self, run_id: str, after_id: int = 0, limit: int | None = None) -> list[MetricRow]:
        query = "SELECT id, step, name, value, time FROM metrics WHERE run = ? AND id > ? ORDER BY id"
        params: tuple[Any, ...] = (run_id, after_id)
        if limit is not None:
            query += " LIMIT ?"
            params += (limit,)
        with self._connect() as conn:
            rows = conn.execute(query, params).fetchall()
        return [MetricRow(r["id"], r["step"], r["name"], r["value"], r["time"]) for r in rows]

    def fronts(self, run_id: str, after_id: int = 0) -> list[FrontRow]:
        with self._connect() as conn:
            rows = conn.execute(
                "SELECT id, step, points, time FROM fronts WHERE run = ? AND id > ? ORDER BY id",
                (run_id, after_id),
            ).fetchall()
        return [FrontRow(r["id"], r["step"], json.loads(r["points"]), r["time"]) for r in rows]

    @staticmethod
    def _run(row: sqlite3.Row) -> RunRecord:
        return RunRecord(
            id=row["id"],
            env=row["env"],
            config=json.loads(row["config"]),
            status=row["status"],
            started=row["started"],
            finished=row["finished"],
            checkpoint=row["checkpoint"],
            sweep=row["sweep"],
            error=row["error"],
            **{column: row[column] for column in _WRITER_COLUMNS if column in row.keys()},  # noqa: SIM118
        )
