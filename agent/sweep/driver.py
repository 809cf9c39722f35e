"""The sweep's driver: the Tune callback that alone writes the run store, the Tuner, and what
happens after the trials (their outcomes, the best checkpoint installed)."""

from __future__ import annotations

import math
import shutil
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agent.callbacks import record_run_rows
from agent.config import PCNConfig
from agent.store import RunRecord, RunStore
from agent.sweep.spec import SweepError, SweepSpec, trial_pcn_config
from agent.sweep.trial import pcn_trial


@dataclass(frozen=True)
class DriverSettings:
    """What the driver's Tune callback needs; all of it survives pickling into Ray's tuner.pkl."""

    sweep: str
    env: str
    store_path: str
    num_trials: int
    metric_name: str
    mode: str = "max"
    progress: bool = True


_ACTIVE_DRIVERS: dict[str, Any] = {}
"""The driver callback of each sweep this process is running, by sweep name (see `_driver_callback`)."""


def _driver_callback(settings: DriverSettings) -> Any:
    """The live driver callback for `settings.sweep`, or a new one.

    Ray pickles the run config (callbacks included) into the experiment's tuner.pkl and, on
    `Tuner.restore`, uses the unpickled copy instead of anything the caller passes. The callback
    pickles as a call to this function, so a restored sweep reports through the callback the current
    driver built (with today's --store and code), not through a stale copy.
    """
    active = _ACTIVE_DRIVERS.get(settings.sweep)
    return active if active is not None else driver_callback_class()(settings)


def driver_callback_class() -> type:
    """The `ray.tune.Callback` that writes trials into the run store (built lazily: ray is optional)."""
    global _DRIVER_CLASS
    if _DRIVER_CLASS is None:
        import ray.tune

        _DRIVER_CLASS = type(
            "SweepStoreCallback",
            (_SweepStoreWriter, ray.tune.Callback),
            {"__doc__": _SweepStoreWriter.__doc__, "__module__": __name__},
        )
    return _DRIVER_CLASS


_DRIVER_CLASS: type | None = None


class _SweepStoreWriter:
    """Writes one run per trial (tagged with the sweep) and every result into the run store.

    Mixed into `ray.tune.Callback` by `driver_callback_class`. Runs are named `<sweep>-<trial id>`;
    a trial started again after an interrupted driver gets `<sweep>-<trial id>-<attempt>`.
    """

    def __init__(self, settings: DriverSettings) -> None:
        self.settings = settings
        self.store = RunStore(settings.store_path)
        self.runs: dict[str, str] = {}  # trial id -> run id of its current attempt
        self.attempts = self._attempts_in_store()
        self.best: float | None = None
        self.bar: Any = None

    def __reduce__(self) -> tuple[Any, tuple[DriverSettings]]:
        return _driver_callback, (self.settings,)

    def _attempts_in_store(self) -> dict[str, list[RunRecord]]:
        """This sweep's runs already in the store, by trial id, oldest first."""
        prefix = f"{self.settings.sweep}-"
        attempts: dict[str, list[RunRecord]] = {}
        for run in sorted(self.store.list_runs(), key=lambda r: r.started):
            if run.sweep == self.settings.sweep and run.id.startswith(prefix):
                attempts.setdefault(run.id[len(prefix) :].split("-")[0], []).append(run)
        return attempts

    def finished_trials(self) -> int:
        """Trials already done in an earlier session (for the progress bar of a resumed sweep)."""
        return sum(1 for runs in self.attempts.values() if runs[-1].status in ("finished", "failed"))

    def latest_run(self, trial_id: str) -> RunRecord | None:
        runs = self.attempts.get(trial_id)
        return self.store.get_run(runs[-1].id) if runs else None

    # Tune's hooks -------------------------------------------------------------
    def setup(self, **info: Any) -> None:
        from tqdm import tqdm

        self.bar = tqdm(
            total=self.settings.num_trials,
            initial=self.finished_trials(),
            unit="trial",
            desc=self.settings.sweep,
            disable=not self.settings.progress,
            dynamic_ncols=True,
        )

    def on_trial_start(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self._open_run(trial)

    def on_trial_result(self, iteration: int, trials: list, trial: Any, result: dict, **info: Any) -> None:
        run_id = self.runs.get(trial.trial_id) or self._open_run(trial)
        kept, settled = result.get("kept"), result.get("settled")
        record_run_rows(  # as StoreCallback does for `pcn train`; one transaction for the training rows
            self.store,
            run_id,
            train=result.get("train", []),
            evaluations=result.get("evals", []),
            kept=None if kept is None else (int(kept[0]), int(kept[1])),
            settled=None if settled is None else (int(settled[0]), dict(settled[1])),
        )

    def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        run_id = self.runs.pop(trial.trial_id, None)
        if run_id is None:
            return
        status = trial.last_result.get("status", "finished")
        checkpoint = trial.checkpoint
        local = checkpoint is not None and checkpoint.filesystem.type_name == "local"
        self.store.finish_run(
            run_id, "stopped" if status == "stopped" else "finished", checkpoint=checkpoint.path if local else None
        )
        value = trial.last_result.get("eval", {}).get(self.settings.metric_name)
        self._advance(f"{run_id}: {self.settings.metric_name} {_fmt(value)}", value)

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        run_id = self.runs.get(trial.trial_id) or self._open_run(trial)
        del self.runs[trial.trial_id]
        error = _trial_error(trial) or "the trial failed (see error.txt in its folder of the Ray experiment)"
        self.store.finish_run(run_id, "failed", error=error)
        self._advance(f"{run_id} failed: {error}", None)

    def on_experiment_end(self, trials: list, **info: Any) -> None:
        if self.bar is not None:
            self.bar.close()

    # ------------------------------------------------------------------------
    def _open_run(self, trial: Any) -> str:
        """A new run for this attempt of the trial; an older attempt still `running` was cut off."""
        previous = self.attempts.setdefault(trial.trial_id, [])
        suffix = f"-{len(previous) + 1}" if previous else ""
        run_id = f"{self.settings.sweep}-{trial.trial_id}{suffix}"
        stale = self.latest_run(trial.trial_id)
        if stale is not None and stale.status in ("running", "stopped"):
            reason = f"sweep driver interrupted; the trial restarted as {run_id}"
            self.store.finish_run(stale.id, "stopped", error=reason)
        config = trial_pcn_config(trial.config).to_dict()
        self.store.create_run(self.settings.env, config, run_id=run_id, sweep=self.settings.sweep)
        previous.append(self.store.get_run(run_id))  # type: ignore[arg-type]
        self.runs[trial.trial_id] = run_id
        return run_id

    def _advance(self, line: str, value: float | None) -> None:
        if value is not None and math.isfinite(value):
            better = max if self.settings.mode == "max" else min
            self.best = value if self.best is None else better(self.best, value)
        if self.bar is not None:
            if not self.bar.disable:
                self.bar.write(line)
            self.bar.set_postfix(best=_fmt(self.best), refresh=False)
            self.bar.update(1)

    def close(self, reason: str) -> None:
        """Mark runs of trials that never completed as stopped (a resume starts them again)."""
        for run_id in self.runs.values():
            self.store.finish_run(run_id, "stopped", error=reason)
        self.runs.clear()
        if self.bar is not None:
            self.bar.close()


def _fmt(value: float | None) -> str:
    return "n/a" if value is None or not math.isfinite(value) else f"{value:.4g}"


def _trial_error(trial: Any) -> str:
    """The last line of a failed trial's traceback (the exception), as Tune wrote it down.

    Tune writes error.txt into the trial's local folder before it calls the callbacks, and copies it
    to the storage later, so the local file comes first.
    """
    local = Path(trial.error_file) if getattr(trial, "error_file", None) else None
    text = local.read_text(errors="replace") if local is not None and local.is_file() else trial.get_error()
    lines = [line.strip() for line in str(text or "").splitlines() if line.strip()]
    return lines[-1][:500] if lines else ""


# --------------------------------------------------------------------------- the Tuner
def _tuner(
    spec: SweepSpec, experiment: Path, driver: Any, max_concurrent: int | None, resume: bool, restart_errored: bool
) -> Any:
    """A new Tuner for the sweep, or the one restored from `experiment`."""
    from ray import tune
    from ray.tune.logger import JsonLoggerCallback
    from ray.tune.search import BasicVariantGenerator

    trainable = tune.with_resources(pcn_trial, {"cpu": spec.cpus_per_trial})
    if resume:
        return tune.Tuner.restore(str(experiment), trainable, resume_unfinished=True, restart_errored=restart_errored)
    search = BasicVariantGenerator(
        max_concurrent=max_concurrent or 0, constant_grid_search=True, random_state=spec.search_seed
    )
    tune_config = tune.TuneConfig(num_samples=spec.num_samples if spec.search == "random" else 1, search_alg=search)
    run_config = tune.RunConfig(
        name=experiment.name,
        storage_path=str(experiment.parent),
        verbose=0,
        callbacks=[driver, JsonLoggerCallback()],  # JSON results keep Ray's own analysis tools working
        failure_config=tune.FailureConfig(max_failures=0),
    )
    return tune.Tuner(trainable, param_space=param_space(spec), tune_config=tune_config, run_config=run_config)


def param_space(spec: SweepSpec) -> dict[str, Any]:
    """Tune's search space: the shared fields, the searched ones, and a grid over the seeds.

    Random draws are held constant across the seed grid (constant_grid_search), so every drawn
    configuration runs on every seed.
    """
    from ray import tune

    space: dict[str, Any] = {**spec.base_config(), "seed": tune.grid_search(spec.seeds)}
    types = typing.get_type_hints(PCNConfig)
    for name, values in spec.params.items():
        if spec.search == "grid":
            space[name] = tune.grid_search(values)
        elif isinstance(values, list):
            space[name] = tune.choice(values)
        elif types[name] is int:
            sampler = tune.lograndint if values["log"] else tune.randint
            space[name] = sampler(values["low"], values["high"] + 1)  # Ray's upper bound is exclusive
        else:
            space[name] = (tune.loguniform if values["log"] else tune.uniform)(values["low"], values["high"])
    return space


# --------------------------------------------------------------------------- after the sweep
@dataclass
class TrialOutcome:
    trial_id: str
    params: dict[str, Any]
    value: float | None
    checkpoint: Any
    error: bool
    completed: bool
    """Reported its final result (an interrupted driver leaves trials that did not)."""


def trial_outcomes(results: Any, spec: SweepSpec) -> list[TrialOutcome]:
    """Every trial of a Tune ResultGrid with its final metric value and checkpoint."""
    outcomes = []
    for result in results:
        metrics = result.metrics or {}
        value = metrics.get("eval", {}).get(spec.metric_name)
        finite = value is not None and math.isfinite(value)
        params = {k: v for k, v in (result.config or {}).items() if k in spec.params or k == "seed"}
        completed = result.error is None and metrics.get("status") in ("finished", "stopped")
        outcomes.append(
            TrialOutcome(
                str(metrics.get("trial_id", "")),
                params,
                float(value) if finite else None,
                result.checkpoint,
                result.error is not None,
                completed,
            )
        )
    return outcomes


def best_outcome(outcomes: list[TrialOutcome], mode: str) -> TrialOutcome | None:
    ranked = [o for o in outcomes if o.completed and o.value is not None and o.checkpoint is not None]
    if not ranked:
        return None
    return (max if mode == "max" else min)(ranked, key=lambda o: o.value)  # type: ignore[arg-type, return-value]


def install_best_checkpoint(checkpoint: Any, destination: Path) -> Path:
    """Copy the best trial's checkpoint to `destination`, validated, replacing an older best the
    way `save_checkpoint` replaces a folder: staged as a hidden sibling that
    `recover_interrupted_saves` knows, then swapped in, so a reader finds the old or the new one."""
    # checkpoint.py's own staging and swap, so there is one atomic replace in the project
    from agent.checkpoint import META_FILE, CheckpointError, _durable, _move_into_place, _sibling, load_checkpoint

    if destination.exists() and not (destination / META_FILE).is_file():
        raise SweepError(f"{destination}: exists and is not a checkpoint folder; not replacing it")
    destination.parent.mkdir(parents=True, exist_ok=True)
    staging = _sibling(destination, "tmp")
    staging.mkdir()
    try:
        checkpoint.to_directory(str(staging))
        load_checkpoint(staging)
        _durable(staging)
        _move_into_place(staging, destination)
    except CheckpointError as exc:
        raise SweepError(f"the best trial's checkpoint does not load: {exc}") from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return destination
