"""Callbacks receive values, and one function writes a run's rows (for `pcn train` and sweeps alike)."""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Any

from agent.callbacks import KEPT_STEP, Callback, StoreCallback, record_run_rows
from agent.config import PCNConfig, preset_config
from agent.store import RunStore


def rows(store: RunStore, run_id: str) -> list[tuple[int, str, float | None]]:
    return [(m.step, m.name, m.value) for m in store.metrics(run_id)]


def test_record_run_rows_writes_the_names_the_dashboard_reads(tmp_path: Path) -> None:
    store = RunStore(tmp_path / "store.sqlite")
    run_id = store.create_run("ccdst-v0", {})
    points = [{"desired_return": [-1.0, 1.0], "achieved_return": [-1.0, 0.5]}]
    record_run_rows(
        store,
        run_id,
        train=[(10, {"loss": 0.5}), (20, {"loss": 0.25, "steps_per_second": 900.0})],
        evaluations=[(20, {"hypervolume": 3.5}, points)],
        kept=(40, 20),
    )
    assert rows(store, run_id) == [
        (10, "train/loss", 0.5),
        (20, "train/loss", 0.25),
        (20, "train/steps_per_second", 900.0),
        (20, "eval/hypervolume", 3.5),
        (40, KEPT_STEP, 20.0),
    ]
    (front,) = store.fronts(run_id)
    assert front.step == 20 and front.points == points
    record_run_rows(store, run_id)  # nothing to write writes nothing
    assert len(rows(store, run_id)) == 5


def test_store_callback_batches_training_rows_and_flushes_before_an_evaluation(tmp_path: Path) -> None:
    store = RunStore(tmp_path / "store.sqlite")
    run_id = store.create_run("ccdst-v0", {})
    callback = StoreCallback(store, run_id, flush_seconds=3600.0)
    callback.on_train_start(PCNConfig())
    callback.on_iteration(5, {"loss": 1.0})  # the first row flushes (nothing flushed yet)
    callback.on_iteration(10, {"loss": 0.5})
    callback.on_iteration(15, {"loss": 0.25})
    assert rows(store, run_id) == [(5, "train/loss", 1.0)]  # the rest wait for the next flush
    callback.on_evaluation(15, {"hypervolume": 2.0}, [])
    assert rows(store, run_id)[1:] == [(10, "train/loss", 0.5), (15, "train/loss", 0.25), (15, "eval/hypervolume", 2.0)]
    callback.on_iteration(20, {"loss": 0.125})
    callback.on_train_end(20, "finished", None)
    assert rows(store, run_id)[-1] == (20, "train/loss", 0.125)  # flushed at the end; no kept step
    callback.on_train_end(30, "finished", 15)
    assert rows(store, run_id)[-1] == (30, KEPT_STEP, 15.0)


class Recorder(Callback):
    def __init__(self) -> None:
        self.calls: list[tuple[str, tuple[Any, ...]]] = []

    def on_train_start(self, config: PCNConfig) -> None:
        self.calls.append(("start", (config,)))

    def on_iteration(self, step: int, metrics: dict[str, float]) -> None:
        self.calls.append(("iteration", (step, metrics)))

    def on_evaluation(self, step: int, metrics: dict[str, float], points: list[dict[str, Any]]) -> None:
        self.calls.append(("evaluation", (step, metrics, points)))

    def on_settled(self, step: int, metrics: dict[str, float], points: list[dict[str, Any]]) -> None:
        self.calls.append(("settled", (step, metrics, points)))

    def on_train_end(self, step: int, status: str, kept_step: int | None) -> None:
        self.calls.append(("end", (step, status, kept_step)))


def test_the_trainer_hands_callbacks_values_not_itself() -> None:
    from agent.pcn import PCNTrainer

    for hook in ("on_train_start", "on_iteration", "on_evaluation", "on_settled", "on_train_end"):
        assert "trainer" not in inspect.signature(getattr(Callback, hook)).parameters
    config = preset_config("ccdst-v0", total_timesteps=300, seed=0, eval_every=150, keep_best=True)
    recorder = Recorder()
    trainer = PCNTrainer(config, [recorder])
    try:
        result = trainer.train()
    finally:
        trainer.close()
    kinds = [kind for kind, _ in recorder.calls]
    assert kinds[0] == "start" and kinds[-1] == "end" and "iteration" in kinds and "evaluation" in kinds
    assert "settled" not in kinds  # CCDST's preset does not settle
    assert recorder.calls[0][1][0] is config
    iteration_steps = [args[0] for kind, args in recorder.calls if kind == "iteration"]
    assert iteration_steps == sorted(iteration_steps) and all(isinstance(s, int) for s in iteration_steps)
    evaluations = [args for kind, args in recorder.calls if kind == "evaluation"]
    end_step, status, kept_step = recorder.calls[-1][1]
    assert (end_step, status) == (result.steps, "finished")
    # keep_best: the kept evaluation's step is one of the evaluations' steps, the best by hypervolume
    best = max(evaluations, key=lambda e: (e[1]["hypervolume"], e[0]))
    assert kept_step == best[0] and result.metrics == best[1]


def test_a_settled_front_reaches_the_callbacks_and_the_store_before_the_end(tmp_path: Path) -> None:
    from agent.pcn import PCNTrainer

    store = RunStore(tmp_path / "store.sqlite")
    config = preset_config(
        "ccdst-v0",
        total_timesteps=1_500,
        seed=0,
        eval_every=0,
        action_head="mse",
        quantize_actions=False,
        settle_rounds=4,
    )
    run_id = store.create_run("ccdst-v0", config.to_dict())
    recorder = Recorder()
    trainer = PCNTrainer(config, [recorder, StoreCallback(store, run_id)])
    try:
        result = trainer.train()
    finally:
        trainer.close()
    kinds = [kind for kind, _ in recorder.calls]
    assert kinds[-2:] == ["settled", "end"] and kinds.count("settled") == 1
    step, metrics, points = recorder.calls[-2][1]
    assert step == result.steps and metrics == result.metrics and points == result.front_points
    # measured (tests/agent/test_pcn.py has the same run): 5 of 6 commands delivered as evaluated, 6 settled
    settled = {name: value for at, name, value in rows(store, run_id) if name.startswith("settled/")}
    assert settled["settled/fidelity"] == 1.0 and settled["settled/buffer_fidelity"] == 5 / 6
    assert settled["settled/hypervolume"] == result.metrics["hypervolume"]
    assert {at for at, name, _ in rows(store, run_id) if name.startswith("settled/")} == {result.steps}
    evaluated = [value for _, name, value in rows(store, run_id) if name == "eval/fidelity"]
    assert evaluated == [5 / 6]  # the evaluation's own row is as it was
