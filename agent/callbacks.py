"""Callbacks keep logging and saving out of the training loop (as in stable-baselines3).

The trainer calls each hook with values (steps, metrics, front points), never with itself, so a
callback cannot come to depend on the trainer's internals. The run store is the default sink;
`record_run_rows` is the one function that writes a run's rows under the names the dashboard reads,
used by `StoreCallback` (`pcn train`) and the sweep driver alike. Optional sinks such as
TensorBoard would be imported lazily inside their callback and are off by default.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

from agent.store import RunStore

if TYPE_CHECKING:
    from agent.config import PCNConfig
    from agent.kept_evaluations import EvaluationKeeper
    from agent.model import PCNModel

TrainRow = tuple[int, dict[str, float]]
"""(step, training metrics) of one iteration."""
EvalRow = tuple[int, dict[str, float], list[dict[str, Any]]]
"""(step, indicators, front points) of one evaluation."""
logger = logging.getLogger(__name__)

KEPT_STEP = "eval/kept_step"
"""The step of the evaluation a keep_best run returned, logged at the run's last step."""
SETTLED_PREFIX = "settled/"
"""The settled front's indicators (a run with `settle_rounds`), logged once at the run's last step."""


class Callback:
    """Hooks the trainer calls; override what you need."""

    def on_train_start(self, config: PCNConfig) -> None:
        """Before the warm-up episodes, with the run's configuration."""

    def on_iteration(self, step: int, metrics: dict[str, float]) -> None:
        """After each training iteration (updates, then collection), at environment step `step`."""

    def on_evaluation(self, step: int, metrics: dict[str, float], points: list[dict[str, Any]]) -> None:
        """After each evaluation of the learned front: its indicators and its points."""

    def on_evaluated_network(
        self, step: int, model: PCNModel, meta: dict[str, Any], points: list[dict[str, Any]]
    ) -> None:
        """After each evaluation, before `on_evaluation`: the network just evaluated and the checkpoint
        metadata describing it (what `agent.checkpoint.save_checkpoint` takes), valid during the call."""

    def on_settled(self, step: int, metrics: dict[str, float], points: list[dict[str, Any]]) -> None:
        """Once, after `settle_rounds` settled the run's front (`PCNTrainer.settle_front`), before
        `on_train_end`: the settled front's indicators (`buffer_fidelity` among them) and points,
        the run's result and its checkpoint's."""

    def on_train_end(self, step: int, status: str, kept_step: int | None) -> None:
        """Once, with status finished, stopped or failed; `kept_step` is the step of the evaluation
        a keep_best run returned (None when the run returns its last evaluation)."""


def record_run_rows(
    store: RunStore,
    run_id: str,
    train: Iterable[TrainRow] = (),
    evaluations: Iterable[EvalRow] = (),
    kept: tuple[int, int] | None = None,
    settled: tuple[int, dict[str, float]] | None = None,
) -> None:
    """Write rows of a run into the store under `pcn train`'s metric names: `train/<name>` per
    iteration (one transaction for all of them), `eval/<name>` and the front per evaluation,
    `eval/kept_step` at step `kept[0]` with value `kept[1]`, and a settled front's indicators as
    `settled/<name>` at step `settled[0]`."""
    rows = [(step, {f"train/{k}": v for k, v in metrics.items()}) for step, metrics in train]
    if rows:
        store.log_metrics_many(run_id, rows)
    for step, metrics, points in evaluations:
        store.log_metrics(run_id, step, {f"eval/{k}": v for k, v in metrics.items()})
        store.log_front(run_id, step, points)
    if kept is not None:
        store.log_metrics(run_id, kept[0], {KEPT_STEP: float(kept[1])})
    if settled is not None:
        store.log_metrics(run_id, settled[0], {f"{SETTLED_PREFIX}{k}": v for k, v in settled[1].items()})


class StoreCallback(Callback):
    """Writes metrics and fronts into the run store, batching training metrics to a few writes a second,
    and keeps each evaluation's network in the run's folder next to the store (`agent.kept_evaluations`)."""

    def __init__(self, store: RunStore, run_id: str, flush_seconds: float = 0.5) -> None:
        self.store = store
        self.run_id = run_id
        self.flush_seconds = flush_seconds
        self._pending: list[TrainRow] = []
        self._last_flush = -math.inf  # the first row goes out at once (monotonic time may start near 0)
        self.keeper: EvaluationKeeper | None = None

    def on_train_start(self, config: PCNConfig) -> None:
        from agent.kept_evaluations import EvaluationKeeper, evaluations_dir  # torch: only when training

        try:
            self.keeper = EvaluationKeeper(evaluations_dir(self.store.path, self.run_id), config.keep_evaluations)
        except ValueError as exc:  # a run id that cannot name a folder: its evaluations are not kept
            logger.warning("not keeping evaluations: %s", exc)

    def on_evaluated_network(
        self, step: int, model: PCNModel, meta: dict[str, Any], points: list[dict[str, Any]]
    ) -> None:
        if self.keeper is None:
            return
        try:
            self.keeper.keep(step, model, meta, points)
        except OSError as exc:  # a full disk must not end the training run
            logger.warning("could not keep the evaluation at step %d: %s", step, exc)

    def _flush(self) -> None:
        record_run_rows(self.store, self.run_id, train=self._pending)
        self._pending = []
        self._last_flush = time.monotonic()

    def on_iteration(self, step: int, metrics: dict[str, float]) -> None:
        self._pending.append((step, dict(metrics)))
        if time.monotonic() - self._last_flush >= self.flush_seconds:
            self._flush()

    def on_evaluation(self, step: int, metrics: dict[str, float], points: list[dict[str, Any]]) -> None:
        self._flush()
        record_run_rows(self.store, self.run_id, evaluations=[(step, metrics, points)])

    def on_settled(self, step: int, metrics: dict[str, float], points: list[dict[str, Any]]) -> None:
        self._flush()
        record_run_rows(self.store, self.run_id, settled=(step, metrics))

    def on_train_end(self, step: int, status: str, kept_step: int | None) -> None:
        self._flush()
        if kept_step is not None:  # keep_best: say which evaluation the run returned
            record_run_rows(self.store, self.run_id, kept=(step, kept_step))
