"""`pcn sweep`: the command (registered through the pcn.commands entry point, without importing Ray)."""

from __future__ import annotations

import argparse
import json
import logging
import signal
import statistics
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from agent.cli import CLIError
from agent.store import DEFAULT_STORE
from agent.sweep.driver import (
    _ACTIVE_DRIVERS,
    DriverSettings,
    TrialOutcome,
    _tuner,
    best_outcome,
    driver_callback_class,
    install_best_checkpoint,
    trial_outcomes,
)
from agent.sweep.ray_session import ray_session
from agent.sweep.spec import (
    BUNDLED_SWEEPS,
    SweepError,
    SweepSpec,
    first_trial_config,
    load_sweep,
    resolve_sweep_path,
    trial_pcn_config,
)

logger = logging.getLogger(__name__)

DEFAULT_STORAGE = Path("runs") / "sweeps"
DEFAULT_CHECKPOINTS = Path("runs") / "checkpoints"
SPEC_FILE = "pcn-sweep.json"
"""Written into the Ray experiment folder, so a resume can refuse a changed search space."""


def register(sub: argparse._SubParsersAction) -> None:
    """Add `pcn sweep` to the `pcn` command (without importing ray: it is an optional extra)."""
    bundled = ", ".join(sorted(path.stem for path in BUNDLED_SWEEPS.glob("*.yaml")))
    p = sub.add_parser(
        "sweep",
        help="grid or random hyperparameter search on Ray Tune (locally or on a cluster)",
        description="Run the hyperparameter sweep a YAML file describes (format: the docstring of "
        f"agent/sweep/), or a bundled sweep by name: {bundled}. Each trial trains one PCN on one CPU and "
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
    """`pcn sweep`: a SweepError (a mistake in the file, a cluster that cannot be joined) is one line."""
    try:
        return _run_sweep(args)
    except SweepError as exc:
        raise CLIError(str(exc)) from None


def _run_sweep(args: argparse.Namespace) -> int:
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


# --------------------------------------------------------------------------- the summary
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
