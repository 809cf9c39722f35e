"""The SQLite run store: what trainers write is what a tailing reader sees, in order."""

from __future__ import annotations

import math
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from agent.store import RunStore


def test_runs_metrics_and_fronts_round_trip(tmp_path: Path) -> None:
    store = RunStore(tmp_path / "s.sqlite")
    run = store.create_run("ccdst-v0", {"seed": 1}, sweep="grid")
    store.log_metrics(run, 10, {"train/loss": 0.5, "eval/hypervolume": math.nan})
    store.log_metrics(run, 20, {"train/loss": 0.25})
    store.log_front(run, 20, [{"achieved_return": [-1.0, 1.0]}])
    record = store.get_run(run)
    assert record is not None and record.status == "running" and record.sweep == "grid"
    assert record.config == {"seed": 1}
    rows = store.metrics(run)
    assert [(r.step, r.name, r.value) for r in rows] == [
        (10, "train/loss", 0.5),
        (10, "eval/hypervolume", None),
        (20, "train/loss", 0.25),
    ]
    assert [r.name for r in store.metrics(run, after_id=rows[0].id)] == ["eval/hypervolume", "train/loss"]
    assert store.fronts(run)[0].points == [{"achieved_return": [-1.0, 1.0]}]
    store.finish_run(run, "finished", checkpoint="/x")
    record = store.get_run(run)
    assert record is not None and record.status == "finished" and record.finished and record.checkpoint == "/x"
    with pytest.raises(ValueError):
        store.finish_run(run, "exploded")


def test_store_uses_wal_and_a_reader_sees_another_process_write(tmp_path: Path) -> None:
    path = tmp_path / "s.sqlite"
    store = RunStore(path)
    assert sqlite3.connect(path).execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    code = (
        f"from agent.store import RunStore; s = RunStore({str(path)!r}); r = s.create_run('e', {{}}, run_id='x');"
        "s.log_metrics(r, 1, {'a': 1.0})"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
    assert [r.id for r in store.list_runs()] == ["x"]
    assert store.metrics("x")[0].value == 1.0


def test_reading_a_missing_store_without_create_fails(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        RunStore(tmp_path / "missing.sqlite", create=False)
    assert not (tmp_path / "missing.sqlite").exists()
