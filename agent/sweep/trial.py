"""One trial of a sweep, run by a Ray worker: a PCN run that reports to the driver.

A trial never touches the run store; its callback sends everything the store needs (training rows,
evaluations with their fronts, the kept evaluation's step) to the driver with `ray.tune.report`.
"""

from __future__ import annotations

import logging
import tempfile
import time
from pathlib import Path
from typing import Any

from agent.callbacks import Callback
from agent.sweep.spec import trial_pcn_config

logger = logging.getLogger(__name__)

REPORT_SECONDS = 1.0
"""How often a trial sends its training rows: each report is a round trip to the driver."""


class TuneReportCallback(Callback):
    """Sends a trial's training rows and evaluations to the driver through `ray.tune.report`.

    Training rows are batched to about one report a second (each report is a round trip to the
    driver); evaluations go at once, so the dashboard sees them live. The last report carries the
    step of the evaluation a keep_best run returned (`kept`), which the driver records as
    `eval/kept_step`, and a settled front's indicators (`settled`, recorded as `settled/<name>`), as
    `pcn train` does.
    """

    def __init__(self, report_seconds: float = REPORT_SECONDS) -> None:
        self.report_seconds = report_seconds
        self._train: list[list[Any]] = []
        self._evals: list[list[Any]] = []
        self._step = 0
        self._last_eval: dict[str, float] = {}
        self._kept: list[int] | None = None
        self._settled: list[Any] | None = None
        self._last_report = time.monotonic()

    def on_iteration(self, step: int, metrics: dict[str, float]) -> None:
        self._step = step
        self._train.append([step, dict(metrics)])
        if time.monotonic() - self._last_report >= self.report_seconds:
            self.report()

    def on_evaluation(self, step: int, metrics: dict[str, float], points: list[dict[str, Any]]) -> None:
        self._step, self._last_eval = step, dict(metrics)
        self._evals.append([step, dict(metrics), points])
        self.report()

    def on_settled(self, step: int, metrics: dict[str, float], points: list[dict[str, Any]]) -> None:
        self._settled = [step, dict(metrics)]

    def on_train_end(self, step: int, status: str, kept_step: int | None) -> None:
        self._step = step
        self._kept = None if kept_step is None else [step, kept_step]

    def report(
        self, status: str = "running", checkpoint: Any = None, final_eval: dict[str, float] | None = None
    ) -> None:
        """One Tune result: pending rows, the latest evaluation (what ranks the trial; `final_eval`,
        the run's result, in the last report) and the status."""
        import ray.tune

        result = {
            "step": self._step,
            "status": status,
            "train": self._train,
            "evals": self._evals,
            "eval": dict(self._last_eval if final_eval is None else final_eval),
        }
        if status != "running" and self._kept is not None:
            result["kept"] = self._kept
        if status != "running" and self._settled is not None:
            result["settled"] = self._settled
        ray.tune.report(result, checkpoint=checkpoint)
        self._train, self._evals = [], []
        self._last_report = time.monotonic()


def pcn_trial(trial_config: dict[str, Any]) -> None:
    """Ray Tune trainable: one PCN run that reports to the driver and ends with its checkpoint.

    It never touches the run store (the driver alone writes it) and always starts from scratch: a
    checkpoint holds the policy, not the buffer and optimiser state that training would resume from.
    """
    import ray.tune

    from agent.pcn import PCNTrainer

    trial_name = ray.tune.get_context().get_trial_name()
    if ray.tune.get_checkpoint() is not None:
        logger.info("trial %s restarts from scratch (checkpoints hold no training state)", trial_name)
    reporter = TuneReportCallback()
    command = f"pcn sweep (trial {trial_name})"
    trainer = PCNTrainer(trial_pcn_config(trial_config), [reporter], command=command)
    try:
        result = trainer.train()
        with tempfile.TemporaryDirectory(prefix="pcn-trial-") as tmp:
            folder = trainer.save(Path(tmp) / "checkpoint", wall_time=result.wall_time)
            # report() copies the folder into the experiment's storage before it returns.
            checkpoint = ray.tune.Checkpoint.from_directory(str(folder))
            reporter.report(result.status, checkpoint, final_eval=result.metrics)
    finally:
        trainer.close()
