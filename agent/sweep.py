"""`pcn sweep`: grid and random hyperparameter search over PCN on Ray Tune, locally or on a cluster.

A sweep is one YAML file (the thesis's grids ship in `agent/presets/sweeps/`, and `pcn sweep NAME`
finds them by name):

    name: ccdst-thesis-grid     # optional, default the file's stem; tags the runs in the run store and
                                # names the Ray experiment folder and the best checkpoint (<name>-best)
    env: ccdst-v0               # Gymnasium id; its preset (agent.config.PRESETS) is every trial's base
    steps: 100000               # total_timesteps of each trial (default: the preset's)
    seeds: [0, 1, 2]            # every configuration runs once per seed (default [0])
    search: grid                # grid: every combination of `params`; random: `num_samples` draws
    num_samples: 20             # random only: configurations drawn, each run on every seed
    search_seed: 0              # random only: seed of the draws, so a random sweep can be repeated
    metric: eval/hypervolume    # ranks trials by their final evaluation (any eval/<indicator>)
    mode: max                   # max or min; default min for igd, additive_epsilon,
                                # maximum_utility_loss and sparsity, max otherwise
    cpus_per_trial: 1           # CPUs Ray reserves per trial; also torch's thread count
    params:                     # the searched PCNConfig fields
      learning_rate: [0.001, 0.01]         # a list: grid values, or a uniform choice when random
      noise_start: {low: 0.05, high: 0.5}  # random only: uniform (`log: true`: log-uniform); integer
                                           # fields draw integers with `high` included
    fixed:                      # PCNConfig fields set in every trial, on top of the preset
      eval_every: 10000

A grid sweep runs prod(len(values)) * len(seeds) trials, a random one num_samples * len(seeds).
`env_id`, `seed`, `total_timesteps` and `torch_threads` come from the top-level keys only.

Data flow (only the driver writes the store): each trial is a Ray Tune function
trainable running a `PCNTrainer` whose callback sends its training rows and evaluations to the driver
with `ray.tune.report`, about once a second and at every evaluation. The driver's `ray.tune.Callback`
writes one run per trial into the run store (run id `<sweep>-<trial id>`, `runs.sweep` = the sweep
name) under the metric names `pcn train` uses, so the dashboard monitors sweep trials like any run.
A trial ends by reporting its checkpoint folder (our format, written by `PCNTrainer.save`), which Ray
keeps in the experiment folder and the run's `checkpoint` names; the best trial's is copied to
`<checkpoints>/<sweep>-best`, which its run names instead.

Resume: Ctrl-C or SIGTERM stops a sweep cleanly (Tune saves its state; open runs are marked
stopped). Running the same sweep again (or with `--resume`) restores the Ray experiment in
`<storage>/<name>`: finished trials are not repeated; trials that were cut off start over (a
trial's checkpoint holds no buffer or optimiser state) as a new run `<run id>-2` next to the stopped
one; failed trials run again only with `--restart-errored`. A changed sweep file is refused, since
Tune cannot change a search space on resume.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import secrets
import shutil
import signal
import statistics
import sys
import tempfile
import threading
import time
import typing
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agent.callbacks import Callback
from agent.cli import CLIError
from agent.config import PCNConfig, preset_config
from agent.store import DEFAULT_STORE, RunRecord, RunStore

if TYPE_CHECKING:
    from agent.pcn import PCNTrainer

logger = logging.getLogger(__name__)

BUNDLED_SWEEPS = Path(__file__).parent / "presets" / "sweeps"
DEFAULT_STORAGE = Path("runs") / "sweeps"
DEFAULT_CHECKPOINTS = Path("runs") / "checkpoints"
SPEC_FILE = "pcn-sweep.json"
"""Written into the Ray experiment folder, so a resume can refuse a changed search space."""

RESERVED_FIELDS = {"env_id": "env", "seed": "seeds", "total_timesteps": "steps", "torch_threads": "cpus_per_trial"}
MINIMISED_METRICS = frozenset({"igd", "additive_epsilon", "maximum_utility_loss", "sparsity"})
RANGE_KEYS = frozenset({"low", "high", "log"})
REPORT_SECONDS = 1.0
"""How often a trial sends its training rows: each report is a round trip to the driver."""


# --------------------------------------------------------------------------- the sweep file
@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep file."""

    name: str
    env: str
    steps: int | None = None
    seeds: list[int] = field(default_factory=lambda: [0])
    search: str = "grid"
    num_samples: int = 1
    search_seed: int = 0
    metric: str = "eval/hypervolume"
    mode: str = "max"
    cpus_per_trial: int = 1
    params: dict[str, Any] = field(default_factory=dict)
    fixed: dict[str, Any] = field(default_factory=dict)

    @property
    def metric_name(self) -> str:
        """The indicator's name in a trial's evaluation (the metric without its `eval/` prefix)."""
        return self.metric.removeprefix("eval/")

    def num_trials(self) -> int:
        configurations = math.prod(len(v) for v in self.params.values()) if self.search == "grid" else self.num_samples
        return configurations * len(self.seeds)

    def base_config(self) -> dict[str, Any]:
        """The PCNConfig fields every trial shares (before the searched ones and the seed)."""
        values: dict[str, Any] = {"env_id": self.env, **self.fixed, "torch_threads": self.cpus_per_trial}
        if self.steps is not None:
            values["total_timesteps"] = self.steps
        return values

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


SWEEP_KEYS = frozenset(f.name for f in dataclasses.fields(SweepSpec))


def resolve_sweep_path(text: str) -> Path:
    """A sweep file given by path, or by the name of a bundled sweep (`pcn sweep tiny-ccdst`)."""
    path = Path(text)
    if path.is_file():
        return path
    bundled = BUNDLED_SWEEPS / f"{text}.yaml"
    if bundled.is_file():
        return bundled
    names = ", ".join(sorted(p.stem for p in BUNDLED_SWEEPS.glob("*.yaml")))
    raise CLIError(f"{text}: no such sweep file, nor a bundled sweep (bundled: {names})")


def load_sweep(path: Path, name: str | None = None) -> SweepSpec:
    """Parse and validate a sweep file; every mistake is a CLIError naming the file and the key."""
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise CLIError(f"{path}: not a readable YAML file ({exc})") from None
    if not isinstance(data, dict):
        raise CLIError(f"{path}: expected a mapping with at least `env` and `params`")
    unknown = sorted(set(data) - SWEEP_KEYS)
    if unknown:
        raise CLIError(f"{path}: unknown keys {unknown}; known: {sorted(SWEEP_KEYS)}")
    if "env" not in data:
        raise CLIError(f"{path}: `env` is required")
    search = _choice(path, "search", data.get("search", "grid"), ("grid", "random"))
    metric = str(data.get("metric", "eval/hypervolume"))
    if not metric.startswith("eval/") or metric == "eval/":
        raise CLIError(f"{path}: `metric` must be eval/<indicator> (e.g. eval/hypervolume), got {metric!r}")
    params, fixed = _fields(
        path, search, _mapping(path, "params", data.get("params")), _mapping(path, "fixed", data.get("fixed"))
    )
    steps = data.get("steps")
    spec = SweepSpec(
        name=str(name or data.get("name") or path.stem),
        env=str(data["env"]),
        steps=None if steps is None else _integer(path, "steps", steps),
        seeds=_seeds(path, data.get("seeds", [0])),
        search=search,
        num_samples=_integer(path, "num_samples", data.get("num_samples", 1)),
        search_seed=_integer(path, "search_seed", data.get("search_seed", 0), minimum=0),
        metric=metric,
        mode=_choice(path, "mode", data.get("mode", _default_mode(metric)), ("max", "min")),
        cpus_per_trial=_integer(path, "cpus_per_trial", data.get("cpus_per_trial", 1)),
        params=params,
        fixed=fixed,
    )
    _check_values(path, spec)
    return spec


def _default_mode(metric: str) -> str:
    return "min" if metric.removeprefix("eval/") in MINIMISED_METRICS else "max"


def _integer(path: Path, key: str, value: Any, minimum: int = 1) -> int:
    if isinstance(value, float) and value.is_integer():
        value = int(value)  # YAML reads 1e5 as a float
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise CLIError(f"{path}: `{key}` must be an integer >= {minimum}, got {value!r}")
    return value


def _seeds(path: Path, value: Any) -> list[int]:
    values = value if isinstance(value, list) else [value]
    seeds = [_integer(path, "seeds", v, minimum=0) for v in values]
    if not seeds or len(set(seeds)) != len(seeds):
        raise CLIError(f"{path}: `seeds` must be a non-empty list of distinct integers, got {value!r}")
    return seeds


def _choice(path: Path, key: str, value: Any, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise CLIError(f"{path}: `{key}` must be one of {list(allowed)}, got {value!r}")
    return str(value)


def _mapping(path: Path, key: str, value: Any) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise CLIError(f"{path}: `{key}` must be a mapping of PCNConfig fields")
    return dict(value)


def _fields(
    path: Path, search: str, params: dict[str, Any], fixed: dict[str, Any]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """`params` and `fixed` with their names checked against PCNConfig and numbers of the field's type."""
    known = {f.name for f in dataclasses.fields(PCNConfig)}
    types = typing.get_type_hints(PCNConfig)
    overlap = sorted(set(params) & set(fixed))
    if overlap:
        raise CLIError(f"{path}: {overlap} are both searched (params) and fixed")
    for section, values in (("params", params), ("fixed", fixed)):
        for name in values:
            if name in RESERVED_FIELDS:
                raise CLIError(f"{path}: {section}.{name}: set it with the top-level `{RESERVED_FIELDS[name]}`")
            if name not in known:
                raise CLIError(f"{path}: {section}.{name}: not a PCNConfig field; known: {sorted(known)}")
    checked_params = {n: _check_param(path, search, n, types[n], v) for n, v in params.items()}
    checked_fixed = {n: _coerce(path, f"fixed.{n}", types[n], v) for n, v in fixed.items()}
    return checked_params, checked_fixed


def _check_values(path: Path, spec: SweepSpec) -> None:
    """Every searched value, on its own on top of the fixed fields, makes a valid PCNConfig."""
    for name, value in _config_probes(spec):
        try:
            trial_pcn_config({**spec.base_config(), **({name: value} if name else {})})
        except (TypeError, ValueError) as exc:
            where = f"params.{name} = {value!r}" if name else "fixed"
            raise CLIError(f"{path}: {where}: {exc}") from None


def _check_param(path: Path, search: str, name: str, hint: Any, value: Any) -> Any:
    """A searched field's values: a non-empty list, or for random search a {low, high, log} range."""
    where = f"params.{name}"
    if isinstance(value, list):
        if not value:
            raise CLIError(f"{path}: {where}: the list of values is empty")
        return [_coerce(path, where, hint, v) for v in value]
    if isinstance(value, dict) and search == "random":
        if set(value) - RANGE_KEYS or not {"low", "high"} <= set(value):
            raise CLIError(f"{path}: {where}: a range is {{low, high, log}}, got {value!r}")
        if hint not in (int, float):
            raise CLIError(f"{path}: {where}: ranges need a numeric field")
        low, high = _coerce(path, where, hint, value["low"]), _coerce(path, where, hint, value["high"])
        log = value.get("log", False)
        if not isinstance(log, bool) or not low < high or (log and low <= 0):
            raise CLIError(f"{path}: {where}: need low < high (and low > 0 with log: true), got {value!r}")
        return {"low": low, "high": high, "log": log}
    allowed = "a list of values or a {low, high, log} range" if search == "random" else "a list of values"
    raise CLIError(f"{path}: {where}: expected {allowed} (a single value belongs in `fixed`), got {value!r}")


def _coerce(path: Path, where: str, hint: Any, value: Any) -> Any:
    """Numbers as the field's type: YAML reads `1e-3` as a string and `1e5` as a float."""
    if hint is float and not isinstance(value, bool):
        try:
            return float(value)
        except (TypeError, ValueError):
            raise CLIError(f"{path}: {where}: expected a number, got {value!r}") from None
    if hint is int and not isinstance(value, bool):
        number = value
        if isinstance(value, str | float):
            try:
                number = float(value)
            except ValueError:
                number = None
        if isinstance(number, float) and number.is_integer():
            return int(number)
        if not isinstance(number, int):
            raise CLIError(f"{path}: {where}: expected an integer, got {value!r}")
    return value


def _config_probes(spec: SweepSpec) -> Iterator[tuple[str | None, Any]]:
    """The fixed fields alone, then each searched value on its own (range ends for ranges)."""
    yield None, None
    for name, value in spec.params.items():
        for probe in [value["low"], value["high"]] if isinstance(value, dict) else value:
            yield name, probe


def first_trial_config(spec: SweepSpec) -> dict[str, Any]:
    """The PCNConfig fields of one trial, for checking before Ray starts that a trainer can be built."""
    values = {n: (v["low"] if isinstance(v, dict) else v[0]) for n, v in spec.params.items()}
    return {**spec.base_config(), **values, "seed": spec.seeds[0]}


def trial_pcn_config(trial_config: dict[str, Any]) -> PCNConfig:
    """A trial's full PCNConfig: the environment's preset with the trial's fields on top."""
    values = dict(trial_config)
    return preset_config(values.pop("env_id"), **values)


# --------------------------------------------------------------------------- the trial (a Ray worker)
class TuneReportCallback(Callback):
    """Sends a trial's training rows and evaluations to the driver through `ray.tune.report`.

    Training rows are batched to about one report a second (each report is a round trip to the
    driver); evaluations go at once, so the dashboard sees them live.
    """

    def __init__(self, report_seconds: float = REPORT_SECONDS) -> None:
        self.report_seconds = report_seconds
        self._train: list[list[Any]] = []
        self._evals: list[list[Any]] = []
        self._last_report = time.monotonic()

    def on_iteration(self, trainer: PCNTrainer, step: int, metrics: dict[str, float]) -> None:
        self._train.append([step, dict(metrics)])
        if time.monotonic() - self._last_report >= self.report_seconds:
            self.report(trainer)

    def on_evaluation(
        self, trainer: PCNTrainer, step: int, metrics: dict[str, float], points: list[dict[str, Any]]
    ) -> None:
        self._evals.append([step, dict(metrics), points])
        self.report(trainer)

    def report(self, trainer: PCNTrainer, status: str = "running", checkpoint: Any = None) -> None:
        """One Tune result: pending rows, the latest evaluation (what ranks the trial) and the status."""
        import ray.tune

        result = {
            "step": trainer.global_step,
            "status": status,
            "train": self._train,
            "evals": self._evals,
            "eval": dict(trainer.last_eval),
        }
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
            reporter.report(trainer, result.status, ray.tune.Checkpoint.from_directory(str(folder)))
    finally:
        trainer.close()


# --------------------------------------------------------------------------- the driver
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
        train = [(step, {f"train/{k}": v for k, v in metrics.items()}) for step, metrics in result.get("train", [])]
        self.store.log_metrics_many(run_id, train)  # one transaction per report, not one per row
        for step, metrics, points in result.get("evals", []):
            self.store.log_metrics(run_id, step, {f"eval/{k}": v for k, v in metrics.items()})
            self.store.log_front(run_id, step, points)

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


# --------------------------------------------------------------------------- Ray set-up
_LOCAL_TOKEN = secrets.token_hex(32)
"""Token of the local clusters this process starts. Without one Ray 2.61 writes a token file into the
home directory; Ray caches the token per process, so every local session here uses the same one."""


@contextmanager
def _environment(values: dict[str, str]) -> Iterator[None]:
    """Set environment variables for the duration (Ray reads them at init and at fit)."""
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for key, old in saved.items():
            if old is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = old


QUIET_ENV = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_AIR_NEW_OUTPUT": "0", "TUNE_DISABLE_AUTO_CALLBACK_LOGGERS": "1"}
"""No usage stats; Tune's old, silent reporter at verbose=0 (our progress bar instead of its tables);
no CSV or TensorBoard result files (the run store is the sink; the JSON logger is added explicitly)."""


@contextmanager
def ray_session(address: str | None, temp_dir: Path | None = None) -> Iterator[None]:
    """Ray for the duration: a local cluster on all cores, or a connection to the cluster at `address`.

    Worker output is not echoed to the driver: Tune records each trial's error in its folder.
    """
    import ray

    with _environment(QUIET_ENV):
        if ray.is_initialized():  # the caller's Ray (a notebook, a test): use it and leave it running
            yield
        elif address is None:
            with _local_ray(temp_dir):
                yield
        else:
            _connect(address)
            try:
                yield
            finally:
                ray.shutdown()


def _connect(address: str) -> None:
    """Join the cluster at `address`; a wrong address or a missing token is the user's to fix."""
    import ray
    from ray.exceptions import AuthenticationError

    try:
        ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
    except (ConnectionError, AuthenticationError) as exc:
        raise CLIError(f"cannot join the Ray cluster at {address}: {exc}") from None


@contextmanager
def _local_ray(temp_dir: Path | None) -> Iterator[None]:
    """A local Ray that writes only where we say: session files and file locks under `temp_dir` (by
    default a fresh temporary folder, removed afterwards) rather than /tmp/ray, no dashboard, and no
    token file in the home directory (the token comes from the environment)."""
    import ray

    session_dir = Path(tempfile.mkdtemp(prefix="pcn-ray-") if temp_dir is None else temp_dir).resolve()
    session_dir.mkdir(parents=True, exist_ok=True)
    env = {"RAY_TMPDIR": str(session_dir)}
    if not {"RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH"} & set(os.environ):
        env["RAY_AUTH_TOKEN"] = _LOCAL_TOKEN
    with _environment(env):
        try:
            ray.init(  # "local": a new cluster even when RAY_ADDRESS names another one
                address="local",
                include_dashboard=False,
                log_to_driver=False,
                logging_level=logging.WARNING,
                _temp_dir=str(session_dir),
            )
            yield
        finally:
            ray.shutdown()
            if temp_dir is None:
                shutil.rmtree(session_dir, ignore_errors=True)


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
    """Copy the best trial's checkpoint to `destination`, validated, replacing an older best."""
    from agent.checkpoint import META_FILE, CheckpointError, load_checkpoint

    destination.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{destination.name}-", dir=destination.parent))
    try:
        checkpoint.to_directory(str(staging))
        load_checkpoint(staging)
        if destination.exists():
            if not (destination / META_FILE).is_file():
                raise CLIError(f"{destination}: exists and is not a checkpoint folder; not replacing it")
            old = staging.with_name(staging.name + "-old")
            destination.rename(old)
            shutil.rmtree(old)
        staging.rename(destination)
    except CheckpointError as exc:
        raise CLIError(f"the best trial's checkpoint does not load: {exc}") from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return destination


def top_configurations(outcomes: list[TrialOutcome], mode: str, count: int = 5) -> list[tuple[float, float, int, str]]:
    """(mean, standard deviation, seeds, parameters) of the best configurations over their seeds."""
    groups: dict[str, list[float]] = {}
    for outcome in outcomes:
        if outcome.completed and outcome.value is not None:
            params = _params_text({k: v for k, v in outcome.params.items() if k != "seed"})
            groups.setdefault(params or "(fixed)", []).append(outcome.value)
    rows = [(statistics.fmean(v), statistics.pstdev(v), len(v), p) for p, v in groups.items()]
    return sorted(rows, key=lambda r: r[0], reverse=mode == "max")[:count]


def _params_text(params: dict[str, Any]) -> str:
    return " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in sorted(params.items()))


def _summary(
    spec: SweepSpec,
    outcomes: list[TrialOutcome],
    best: TrialOutcome | None,
    best_run: str | None,
    best_path: Path | None,
    store: Path,
) -> str:
    completed, errors = sum(o.completed for o in outcomes), sum(o.error for o in outcomes)
    lines = [
        f"sweep {spec.name}: {completed} of {spec.num_trials()} trials finished, {errors} failed; "
        f"runs tagged {spec.name!r} in {store}"
    ]
    if best is not None:
        params = _params_text(best.params)
        lines.append(f"best {spec.metric} {best.value:.6g}: run {best_run} ({params})")
        lines.append(f"best checkpoint -> {best_path}")
    top = top_configurations(outcomes, spec.mode)
    if len(top) > 1:
        lines.append(f"top configurations by mean {spec.metric} over seeds:")
        lines += [
            f"  {mean:.6g}" + (f" ± {std:.2g} ({n} seeds)" if n > 1 else "") + f"  {params}"
            for mean, std, n, params in top
        ]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- the command
def register(sub: argparse._SubParsersAction) -> None:
    """Add `pcn sweep` to the `pcn` command (without importing ray: it is an optional extra)."""
    bundled = ", ".join(sorted(path.stem for path in BUNDLED_SWEEPS.glob("*.yaml")))
    p = sub.add_parser(
        "sweep",
        help="grid or random hyperparameter search on Ray Tune (locally or on a cluster)",
        description="Run the hyperparameter sweep a YAML file describes (format: the docstring of "
        f"agent/sweep.py), or a bundled sweep by name: {bundled}. Each trial trains one PCN on one CPU and "
        "reports to this process, which records one run per trial in the run store (the dashboard shows "
        "them live) and copies the best trial's checkpoint to CHECKPOINTS/NAME-best. Running a sweep "
        "again resumes it without repeating finished trials. Needs the extra: pip install 'pcn-explorer[sweep]'.",
    )
    p.add_argument("config", metavar="CONFIG", help="sweep YAML file, or the name of a bundled sweep")
    p.add_argument(
        "--address",
        metavar="ADDR",
        help="Ray cluster to run on: auto (the cluster this machine "
        "belongs to) or HEAD_IP:6379 (default: start a local Ray on all cores)",
    )
    p.add_argument(
        "--max-concurrent",
        type=int,
        metavar="N",
        help="most trials at once (default: as many as the CPUs allow, one per trial)",
    )
    p.add_argument("--name", help="sweep name (default: the file's `name`, else the file's stem)")
    p.add_argument(
        "--store",
        type=Path,
        default=DEFAULT_STORE,
        metavar="FILE",
        help="run store (SQLite) the trials are recorded in (default: %(default)s)",
    )
    p.add_argument(
        "--storage",
        type=Path,
        default=DEFAULT_STORAGE,
        metavar="DIR",
        help="folder of Ray "
        "experiments; the sweep lives in DIR/NAME; on a multi-node cluster every node must see "
        "it at the same path (default: %(default)s)",
    )
    p.add_argument(
        "--checkpoints",
        type=Path,
        default=DEFAULT_CHECKPOINTS,
        metavar="DIR",
        help="folder the best checkpoint is copied to, as NAME-best (default: %(default)s)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="resume DIR/NAME and fail if there is nothing to resume (an existing sweep is resumed even without it)",
    )
    p.add_argument("--restart-errored", action="store_true", help="on resume, run failed trials again")
    p.add_argument(
        "--ray-temp",
        type=Path,
        metavar="DIR",
        help="session files of the local Ray (default: a fresh temporary folder, removed afterwards)",
    )
    p.add_argument("--dry-run", action="store_true", help="check the file and print the number of trials")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(handler=run_sweep)


def run_sweep(args: argparse.Namespace) -> int:
    path = resolve_sweep_path(args.config)
    spec = load_sweep(path, args.name)
    if args.max_concurrent is not None and args.max_concurrent < 1:
        raise CLIError("--max-concurrent must be at least 1")
    if args.address and args.address.startswith("ray://"):
        raise CLIError(
            "Ray Client addresses (ray://) run the sweep driver on the head node, away from the run "
            "store; run pcn sweep on a cluster node with --address auto or HEAD_IP:6379"
        )
    seeds = f"{len(spec.seeds)} seed{'s' if len(spec.seeds) > 1 else ''}"
    searched = ", ".join(spec.params) or "nothing"
    sys.stdout.write(
        f"sweep {spec.name}: {spec.num_trials()} trials of {spec.env} ({spec.search} search over {searched}; {seeds})\n"
    )
    if args.dry_run:
        return 0
    _check_trainer(path, spec)
    try:
        import ray.tune  # noqa: F401
    except ImportError:
        raise CLIError("pcn sweep needs Ray Tune: pip install 'pcn-explorer[sweep]'") from None
    experiment = (args.storage / spec.name).resolve()
    resume = _should_resume(experiment, spec, args.resume)
    if resume and args.max_concurrent is not None:
        logger.warning("--max-concurrent is ignored on resume: Ray Tune keeps the limit the sweep started with")
    if args.address and args.ray_temp:
        logger.warning("--ray-temp is ignored with --address: the cluster keeps its own session files")
    settings = DriverSettings(
        spec.name,
        spec.env,
        str(args.store.resolve()),
        spec.num_trials(),
        spec.metric_name,
        spec.mode,
        progress=not args.no_progress,
    )
    with ray_session(args.address, args.ray_temp):
        return _drive(spec, experiment, settings, args, resume)


def _drive(spec: SweepSpec, experiment: Path, settings: DriverSettings, args: argparse.Namespace, resume: bool) -> int:
    """Run (or resume) the Tuner with our driver callback, then install the best checkpoint."""
    driver = driver_callback_class()(settings)
    _ACTIVE_DRIVERS[spec.name] = driver
    try:
        if not resume:
            experiment.mkdir(parents=True, exist_ok=True)
            (experiment / SPEC_FILE).write_text(json.dumps(spec.to_dict(), indent=2))
        tuner = _tuner(spec, experiment, driver, args.max_concurrent, resume, args.restart_errored)
        with _sigterm_as_interrupt():
            results = tuner.fit()
    finally:
        driver.close("sweep driver interrupted; resume with pcn sweep --resume")
        _ACTIVE_DRIVERS.pop(spec.name, None)
    outcomes = trial_outcomes(results, spec)
    best = best_outcome(outcomes, spec.mode)
    best_run = best_path = None
    if best is not None:
        best_path = install_best_checkpoint(best.checkpoint, args.checkpoints / f"{spec.name}-best")
        best_run = _record_best(driver, best.trial_id, best_path)
    elif any(o.completed for o in outcomes):
        logger.warning("no finished trial reported %s; no best checkpoint written", spec.metric)
    sys.stdout.write(_summary(spec, outcomes, best, best_run, best_path, args.store))
    unfinished = spec.num_trials() - sum(o.completed or o.error for o in outcomes)
    if unfinished:
        sys.stdout.write(f"{unfinished} trials did not finish; resume with: pcn sweep {args.config} --resume\n")
        return 130
    return 1 if any(o.error for o in outcomes) else 0


@contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM (a batch scheduler's warning, `kill`) stops the sweep as Ctrl-C does: Tune saves the
    experiment state and the driver marks the open runs stopped, so `--resume` picks up from there.
    Tune itself stops gracefully on SIGINT and SIGUSR1 only."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: signal.raise_signal(signal.SIGUSR1))
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _record_best(driver: Any, trial_id: str, path: Path) -> str | None:
    """Point the best trial's run at the installed copy (the store has no checkpoint-only update)."""
    run = driver.latest_run(trial_id)
    if run is None:
        return None
    if run.checkpoint != str(path.resolve()):
        driver.store.finish_run(run.id, run.status, checkpoint=str(path.resolve()), error=run.error)
    return run.id


def _should_resume(experiment: Path, spec: SweepSpec, requested: bool) -> bool:
    """Resume when the experiment exists (refusing a changed search space); --resume insists on it."""
    from ray import tune

    if not tune.Tuner.can_restore(str(experiment)):
        if requested:
            raise CLIError(f"{experiment}: no sweep to resume")
        return False
    saved_path = experiment / SPEC_FILE
    saved = json.loads(saved_path.read_text()) if saved_path.is_file() else None
    current = json.loads(json.dumps(spec.to_dict()))
    if saved is not None and saved != current:
        changed = sorted(k for k in current if saved.get(k) != current[k])
        raise CLIError(
            f"{experiment}: this sweep was started with different {changed}; Ray Tune cannot change "
            "a sweep on resume: pass --name for a new sweep (or remove the folder)"
        )
    logger.info("resuming the sweep in %s", experiment)
    return True


def _check_trainer(path: Path, spec: SweepSpec) -> None:
    """Build one trial's trainer before starting Ray, so a mismatched field fails in a second, not in
    every trial (e.g. a max_return of the wrong length for the environment)."""
    import torch

    from agent.pcn import PCNTrainer

    threads = torch.get_num_threads()
    with torch.random.fork_rng(devices=[]):  # the trainer seeds torch and sets its threads: undo both
        try:
            PCNTrainer(trial_pcn_config(first_trial_config(spec))).close()
        except (TypeError, ValueError) as exc:
            raise CLIError(f"{path}: {exc}") from None
        finally:
            torch.set_num_threads(threads)
