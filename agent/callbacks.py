"""Callbacks keep logging and saving out of the training loop (as in stable-baselines3).

The run store is the default sink. Optional sinks such as TensorBoard would be imported lazily
inside their callback and are off by default.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

from agent.store import RunStore

if TYPE_CHECKING:
    from agent.pcn import PCNTrainer


class Callback:
    """Hooks the trainer calls; override what you need."""

    def on_train_start(self, trainer: PCNTrainer) -> None:
        """Before the warm-up episodes."""

    def on_iteration(self, trainer: PCNTrainer, step: int, metrics: dict[str, float]) -> None:
        """After each training iteration (updates, then collection)."""

    def on_evaluation(
        self, trainer: PCNTrainer, step: int, metrics: dict[str, float], points: list[dict[str, Any]]
    ) -> None:
        """After each evaluation of the learned front."""

    def on_train_end(self, trainer: PCNTrainer, status: str) -> None:
        """Once, with status finished, stopped or failed."""


class StoreCallback(Callback):
    """Writes metrics and fronts into the run store, batching training metrics to a few writes a second."""

    def __init__(self, store: RunStore, run_id: str, flush_seconds: float = 0.5) -> None:
        self.store = store
        self.run_id = run_id
        self.flush_seconds = flush_seconds
        self._pending: list[tuple[int, dict[str, float]]] = []
        self._last_flush = 0.0

    def _flush(self) -> None:
        if self._pending:
            self.store.log_metrics_many(self.run_id, self._pending)
        self._pending.clear()
        self._last_flush = time.monotonic()

    def on_iteration(self, trainer: PCNTrainer, step: int, metrics: dict[str, float]) -> None:
        self._pending.append((step, {f"train/{k}": v for k, v in metrics.items()}))
        if time.monotonic() - self._last_flush >= self.flush_seconds:
            self._flush()

    def on_evaluation(
        self, trainer: PCNTrainer, step: int, metrics: dict[str, float], points: list[dict[str, Any]]
    ) -> None:
        self._flush()
        self.store.log_metrics(self.run_id, step, {f"eval/{k}": v for k, v in metrics.items()})
        self.store.log_front(self.run_id, step, points)

    def on_train_end(self, trainer: PCNTrainer, status: str) -> None:
        self._flush()
        if trainer.restored is not None:  # keep_best: say which evaluation the run returned
            self.store.log_metrics(self.run_id, trainer.global_step, {"eval/kept_step": float(trainer.restored.step)})
