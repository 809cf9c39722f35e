"""Training runs started through the API: `pcn train` subprocesses, bounded in number.

Each run is `python -m agent.cli train` with a preset, writing its metrics into the server's run
store and its checkpoint into `checkpoints_dir/<run id>`, where the registry picks it up when the
run ends. Stopping sends SIGTERM, on which the trainer finishes its iteration, saves the
checkpoint and marks the run "stopped". A trainer that dies before recording its end (killed,
crashed while importing) is marked failed here, with the tail of its log, so no run is left
"running" forever.

The trainer writes the run's row itself (it owns the run id's lifetime in the store); until it has
started, the run is known only here and is reported as "starting".
"""

from __future__ import annotations

import logging
import os
import secrets
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from agent.store import RunStore
from server.settings import Settings

logger = logging.getLogger(__name__)

LOG_TAIL_BYTES = 2000


class TrainingBusyError(RuntimeError):
    """As many runs as allowed are already training."""


class RunNotManagedError(LookupError):
    """The run was not started by this server (or is unknown)."""


class RunNotRunningError(RuntimeError):
    """The run has already ended."""


@dataclass
class ManagedRun:
    """A trainer subprocess this server started."""

    id: str
    env: str
    steps: int
    seed: int
    process: subprocess.Popen[bytes]
    out_dir: Path
    log_path: Path
    started: float = field(default_factory=time.time)
    stop_requested: bool = False
    exit_code: int | None = None

    @property
    def alive(self) -> bool:
        return self.exit_code is None


def new_run_id(env: str) -> str:
    """Readable, sortable and unique: `<env>-<UTC time>-<random hex>`; also the checkpoint's folder name."""
    stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    return f"{env}-{stamp}-{secrets.token_hex(3)}"


class RunLauncher:
    """Starts, stops and reaps trainer subprocesses (thread-safe)."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.capacity = settings.max_training_runs
        self._runs: dict[str, ManagedRun] = {}
        self._lock = threading.Lock()

    def start(self, env: str, steps: int, seed: int) -> ManagedRun:
        """Spawn a trainer; raises TrainingBusyError when `max_training_runs` are alive."""
        with self._lock:
            self._reap_locked()
            alive = sum(run.alive for run in self._runs.values())
            if alive >= self.capacity:
                raise TrainingBusyError(
                    f"{alive} of at most {self.capacity} training runs are running; stop one or wait for it to finish"
                )
            run = self._spawn(env, steps, seed)
            self._runs[run.id] = run
        logger.info("started run %s (%s, %d steps, seed %d), pid %d", run.id, env, steps, seed, run.process.pid)
        return run

    def _spawn(self, env: str, steps: int, seed: int) -> ManagedRun:
        settings = self.settings
        run_id = new_run_id(env)
        out_dir = settings.checkpoints_dir.resolve() / run_id
        log_path = settings.logs_dir.resolve() / f"{run_id}.log"
        log_path.parent.mkdir(parents=True, exist_ok=True)
        settings.checkpoints_dir.mkdir(parents=True, exist_ok=True)
        RunStore(settings.store_path)  # create it now: readers never see a store without its tables
        command = [
            sys.executable,
            "-m",
            "agent.cli",
            "train",
            "--env",
            env,
            "--steps",
            str(steps),
            "--seed",
            str(seed),
            "--out",
            str(out_dir),
            "--store",
            str(settings.store_path.resolve()),
            "--run-id",
            run_id,
            "--no-progress",
        ]
        with log_path.open("wb") as log:
            # A session of its own: a Ctrl-C meant for the server does not reach the trainers, which
            # the server stops itself (and waits for) on shutdown.
            process = subprocess.Popen(
                command,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                env={**os.environ, "PYTHONUNBUFFERED": "1"},
            )
        return ManagedRun(run_id, env, steps, seed, process, out_dir, log_path)

    def get(self, run_id: str) -> ManagedRun | None:
        with self._lock:
            self._reap_locked()
            return self._runs.get(run_id)

    def runs(self) -> list[ManagedRun]:
        with self._lock:
            self._reap_locked()
            return list(self._runs.values())

    @property
    def active(self) -> int:
        return sum(run.alive for run in self.runs())

    def stop(self, run_id: str) -> ManagedRun:
        """SIGTERM the run's trainer; raises RunNotManagedError or RunNotRunningError."""
        with self._lock:
            self._reap_locked()
            run = self._runs.get(run_id)
            if run is None:
                raise RunNotManagedError(f"run {run_id!r} was not started by this server, so it cannot stop it")
            if not run.alive:
                raise RunNotRunningError(
                    f"run {run_id!r} has already ended (its trainer exited with code {run.exit_code})"
                )
            run.stop_requested = True
            run.process.send_signal(signal.SIGTERM)
        logger.info("sent SIGTERM to run %s (pid %d)", run_id, run.process.pid)
        return run

    def reap(self) -> None:
        with self._lock:
            self._reap_locked()

    def _reap_locked(self) -> None:
        for run in self._runs.values():
            if run.alive and (code := run.process.poll()) is not None:
                run.exit_code = code
                logger.info("run %s exited with code %d", run.id, code)
                try:
                    self._record_unfinished(run)
                except sqlite3.Error:
                    logger.exception("could not record the end of run %s in the store", run.id)

    def _record_unfinished(self, run: ManagedRun) -> None:
        """Mark a run whose trainer exited without recording its end (never started, or killed)."""
        store = RunStore(self.settings.store_path)
        record = store.get_run(run.id)
        if record is not None and record.status != "running":
            return
        status = "stopped" if run.stop_requested else "failed"
        error = None if run.stop_requested else f"trainer exited with code {run.exit_code}: {self._log_tail(run)}"
        if record is None:
            store.create_run(run.env, {"total_timesteps": run.steps, "seed": run.seed}, run_id=run.id)
        store.finish_run(run.id, status, error=error)

    @staticmethod
    def _log_tail(run: ManagedRun) -> str:
        try:
            with run.log_path.open("rb") as log:
                log.seek(max(0, run.log_path.stat().st_size - LOG_TAIL_BYTES))
                return log.read().decode("utf-8", "replace").strip()
        except OSError:
            return "(no log)"

    def shutdown(self, grace_seconds: float) -> None:
        """SIGTERM every live trainer, wait up to `grace_seconds` for checkpoints, then kill the rest."""
        alive = [run for run in self.runs() if run.alive]
        for run in alive:
            run.stop_requested = True
            run.process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace_seconds
        for run in alive:
            try:
                run.process.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                logger.warning("run %s did not stop within %.0f s; killing it", run.id, grace_seconds)
                run.process.kill()
                run.process.wait()
        self.reap()
