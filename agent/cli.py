"""The `pcn` command: train, evaluate, and (through plugins) serve, sweep, compare and view.

`agent/` never imports `server/`: the server registers its subcommands (`serve`, `viser`) through
the `pcn.commands` entry-point group, which this module discovers at start-up.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import shlex
import signal
import sys
import time
import typing
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

import numpy as np

from agent.callbacks import Callback
from agent.config import PRESETS, PCNConfig, field_docs, field_types, preset_config
from agent.store import DEFAULT_STORE

logger = logging.getLogger("pcn")


class CLIError(Exception):
    """An error shown to the user as one line, with exit status 2."""


def _floats(text: str) -> list[float]:
    try:
        values = [float(x) for x in text.replace(",", " ").split()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not values or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"expected finite numbers, got {text!r}")
    return values


# --------------------------------------------------------------------------- train
# Every PCNConfig field is a `pcn train` flag, built from the dataclass: its name with dashes, its
# docstring as the help, its type as the parser (Literal fields are choices, booleans get a --no-
# form, lists of floats are comma-separated). Adding a field to PCNConfig adds its flag.
FLAG_NAMES: dict[str, tuple[str, ...]] = {
    "total_timesteps": ("--steps", "--total-timesteps"),
    "tanh_output": ("--tanh", "--tanh-output"),
}
"""Fields whose flag is not (only) their dashed name; the first name is the one help shows."""
FIELDS_WITHOUT_FLAGS = ("env_id", "seed")
"""Set by `--env` and `--seed`, which `pcn train` always has."""
FLAG_GROUPS: dict[str, str] = {
    "env_kwargs": "environment",
    "learning_rate": "hyperparameters (named as in morl-baselines)",
    "noise_strategy": "exploration (thesis appendix A)",
    "eval_every": "evaluation",
}
"""The group a field's flag is listed in starts at the field named here and runs, in the order the
fields are declared, to the next one."""


def _json_object(text: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}")
    return value


def _flag_options(name: str, kind: Any, default: Any, doc: str) -> dict[str, Any]:
    """argparse keyword arguments for one config field (never a default: unset flags keep the preset)."""
    shown = default if default is not None else "none"
    options: dict[str, Any] = {
        "dest": name,
        "default": argparse.SUPPRESS,
        "help": f"{doc} [default: preset, else {shown}]".replace("%", "%%"),
    }
    args = typing.get_args(kind)
    if typing.get_origin(kind) is typing.Literal:
        return {**options, "choices": args, "type": type(args[0])}
    if kind is bool or kind == (bool | None):
        return {**options, "action": argparse.BooleanOptionalAction}
    if kind in (int, float, str):
        return {**options, "type": kind, "metavar": {int: "N", float: "X", str: "TEXT"}[kind]}
    if kind in (list[float], list[float] | None):
        return {**options, "type": _floats, "metavar": "X,Y,..."}
    if kind in (dict[str, Any],):
        return {**options, "type": _json_object, "metavar": "JSON"}
    raise TypeError(f"PCNConfig.{name}: no command-line form for {kind}; add one to agent/cli.py:_flag_options")


def add_config_flags(parser: argparse.ArgumentParser, config_class: type = PCNConfig) -> None:
    """One flag per field of `config_class` (a PCNConfig or a subclass), grouped as FLAG_GROUPS says."""
    docs, kinds = field_docs(config_class), field_types(config_class)
    group: Any = parser
    for f in dataclasses.fields(config_class):
        if f.name in FLAG_GROUPS:
            group = parser.add_argument_group(FLAG_GROUPS[f.name])
        if f.name in FIELDS_WITHOUT_FLAGS:
            continue
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        flags = FLAG_NAMES.get(f.name, ("--" + f.name.replace("_", "-"),))
        group.add_argument(*flags, **_flag_options(f.name, kinds[f.name], default, docs.get(f.name, "")))


def config_flag_values(args: argparse.Namespace, config_class: type = PCNConfig) -> dict[str, Any]:
    """The config fields given on the command line (unset flags are absent)."""
    return {f.name: getattr(args, f.name) for f in dataclasses.fields(config_class) if hasattr(args, f.name)}


def add_train_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train a PCN and write a checkpoint folder",
        description="Train a PCN on an environment and write a checkpoint folder. Every run is also "
        "recorded in the run store, which `pcn serve` reads for live monitoring. Presets exist for "
        + ", ".join(sorted(PRESETS))
        + "; any flag overrides its preset value (and a --config file's).",
    )
    p.add_argument("--env", default="ccdst-v0", help="Gymnasium id of the environment (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="seed of every random number (default: %(default)s)")
    p.add_argument("--out", type=Path, required=True, help="checkpoint folder to write")
    p.add_argument(
        "--store",
        type=Path,
        default=DEFAULT_STORE,
        help="run store (SQLite) to record the run in (default: %(default)s)",
    )
    p.add_argument("--no-store", action="store_true", help="do not record the run in a run store")
    p.add_argument("--run-id", help="id of the run in the store (default: a fresh one)")
    p.add_argument("--config", type=Path, help="JSON or YAML file of PCNConfig fields (flags override it)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_config_flags(p)
    p.set_defaults(handler=run_train)


def _load_config_file(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise CLIError(f"{path}: config file not found")
    text = path.read_text()
    if path.suffix in (".yaml", ".yml"):
        import yaml

        data = yaml.safe_load(text)
    else:
        data = json.loads(text)
    if not isinstance(data, dict):
        raise CLIError(f"{path}: expected a mapping of PCNConfig fields")
    return data


def config_from_args(args: argparse.Namespace) -> PCNConfig:
    overrides: dict[str, Any] = _load_config_file(args.config) if args.config else {}
    overrides.pop("env_id", None)
    overrides.update(config_flag_values(args), seed=args.seed)
    try:
        # before anything is recorded: an unknown id is one line naming close matches
        from agent.envs import require_registered_env_id

        require_registered_env_id(args.env)
        return preset_config(args.env, **overrides)
    except (TypeError, ValueError) as exc:
        raise CLIError(str(exc)) from None


class ProgressCallback(Callback):
    """A tqdm bar over environment steps showing steps/s, hypervolume and loss."""

    def __init__(self, total: int, enabled: bool) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, unit="step", disable=not enabled, dynamic_ncols=True)
        self.hv = math.nan
        self.last = 0

    def on_train_start(self, config: PCNConfig) -> None:
        pass

    def on_iteration(self, step: int, metrics: dict[str, float]) -> None:
        self.bar.update(min(step, self.bar.total) - self.last)
        self.last = min(step, self.bar.total)
        self.bar.set_postfix(hv=f"{self.hv:.4g}", loss=f"{metrics['loss']:.3g}", refresh=False)

    def on_evaluation(self, step: int, metrics: dict[str, float], points: list) -> None:
        self.hv = metrics.get("hypervolume", math.nan)

    def on_train_end(self, step: int, status: str, kept_step: int | None) -> None:
        self.bar.close()


def run_train(args: argparse.Namespace) -> int:
    from agent.callbacks import StoreCallback
    from agent.pcn import PCNTrainer
    from agent.store import RunStore

    config = config_from_args(args)
    command = "pcn " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    callbacks: list[Any] = [ProgressCallback(config.total_timesteps, not args.no_progress)]
    try:
        # the trainer derives what the config leaves open (reference point, maximum return, scaling);
        # a derivation that fails is one line naming the flag to pass, and records no run
        trainer = PCNTrainer(config, callbacks, command=command)
    except (TypeError, ValueError) as exc:
        raise CLIError(str(exc)) from None
    store = run_id = None
    if not args.no_store:
        store = RunStore(args.store)
        run_id = store.create_run(config.env_id, trainer.config.to_dict(), run_id=args.run_id)
        trainer.callbacks.append(StoreCallback(store, run_id))
        logger.info("run %s recorded in %s", run_id, args.store)

    def request_stop(signum: int, frame: Any) -> None:
        logger.warning("signal %d: stopping after this iteration and saving the checkpoint", signum)
        trainer.stop_requested = True

    signal.signal(signal.SIGTERM, request_stop)
    signal.signal(signal.SIGINT, request_stop)
    try:
        result = trainer.train()
        out = trainer.save(args.out, wall_time=result.wall_time)
    except Exception as exc:
        if store and run_id:
            store.finish_run(run_id, "failed", error=f"{type(exc).__name__}: {exc}")
        raise
    finally:
        trainer.close()
    if store and run_id:
        store.finish_run(run_id, result.status, checkpoint=str(out.resolve()))
    summary = ", ".join(f"{k} {v:.4g}" for k, v in result.metrics.items())
    sys.stdout.write(f"{result.status}: {result.steps} steps in {result.wall_time:.1f} s -> {out}\n{summary}\n")
    return 0


# --------------------------------------------------------------------------- eval
def add_eval_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval",
        help="re-run a checkpoint's front and print its indicators",
        description="Roll out the greedy policy on every command of the checkpoint's front and print "
        "the indicators of the achieved returns (hypervolume, expected utility, ...).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("checkpoint", type=Path, help="checkpoint folder")
    p.add_argument("--episodes", type=int, default=1, help="rollouts per command (seeds seed, seed+1, ...)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first rollout of each command")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument(
        "--settle",
        type=int,
        default=0,
        metavar="ROUNDS",
        help="settle the front on what the policy delivers: for each missed command try up to ROUNDS "
        "nearby ones (lowered to its outcome, then the tries' outcomes), taking one delivered with the same "
        "trade-off or no smaller hypervolume (agent.evaluation.settle_commands); the saved commands' "
        "fidelity is reported as buffer_fidelity",
    )
    p.add_argument(
        "--settle-horizons",
        type=int,
        default=None,
        metavar="N",
        help="with --settle: first ask each missed command as it is at up to N nearby horizons "
        "(agent.evaluation.nearby_horizons; default: the checkpoint's own settle_horizons, 0 where it has none)",
    )
    p.add_argument(
        "--rewrite-front",
        action="store_true",
        help="write the achieved returns and metrics into the checkpoint's front.json and checkpoint.json "
        "(same weights and commands), so its dots are what this code's rollouts give",
    )
    p.set_defaults(handler=run_eval)


def evaluate_checkpoint(
    path: Path, episodes: int, seed: int, settle: int = 0, settle_horizons: int | None = None
) -> dict[str, Any]:
    """The points and metrics `pcn eval --json` prints: every command of the checkpoint's front
    rolled out `episodes` times (seeds seed, seed + 1, ...), scored with fidelity included; with
    `settle` rounds, the front settled on what the policy delivers (the same seeds each time), first
    at `settle_horizons` nearby horizons (None: the checkpoint config's own, as training settled)."""
    import agent.envs as envs
    from agent.checkpoint import load_checkpoint
    from agent.evaluation import Scorer, evaluate_commands, fidelity, point_dicts, settle_commands, shortfalls

    checkpoint = load_checkpoint(path)
    meta = checkpoint.meta
    scorer = Scorer(np.array(meta.ref_point), meta.config.get("num_eval_weights", 50), envs.known_front(meta.env.id))
    commands = [(np.array(p.desired_return), p.desired_horizon) for p in checkpoint.front.points]
    seeds = [seed + k for k in range(episodes)]
    env = checkpoint.make_env()
    buffer_scores: dict[str, float] = {}
    try:
        points = evaluate_commands(checkpoint.policy, env, commands, seeds)
        if settle:
            buffer_scores = fidelity(
                np.array([p.desired_return for p in points]), np.array([p.achieved_return for p in points])
            )
            horizons = meta.config.get("settle_horizons", 0) if settle_horizons is None else settle_horizons
            if isinstance(horizons, bool) or not isinstance(horizons, int) or horizons < 0:
                raise CLIError(f"{path.name}: settle_horizons must be a whole number >= 0, got {horizons!r}")
            _, points, _ = settle_commands(
                checkpoint.policy,
                env,
                commands,
                points,
                lambda _: seeds,
                settle,
                ref_point=scorer.ref_point,
                horizons=horizons,
            )
    finally:
        env.close()
    metrics = scorer.score(points)
    metrics.update({f"buffer_{name}": value for name, value in buffer_scores.items()})
    shape = (len(points), meta.spaces.reward_dim)
    each = shortfalls(
        np.array([p.desired_return for p in points], dtype=np.float64).reshape(shape),
        np.array([p.achieved_return for p in points], dtype=np.float64).reshape(shape),
    )
    return {
        "checkpoint": str(path),
        "env": meta.env.id,
        "objectives": meta.spaces.objective_names,
        "points": point_dicts(points),
        # per point, per objective: how far it fell below its command, as a share of the range
        # fidelity measures it on (0 where met); a point is delivered where every one is <= 5%
        "shortfalls": each.tolist(),
        "metrics": {k: (v if math.isfinite(v) else None) for k, v in metrics.items()},
    }


def missed_by_objective(result: dict[str, Any]) -> dict[str, int]:
    """How many of an evaluation's commands fall short (beyond fidelity's tolerance) on each
    objective, in `evaluate_checkpoint`'s result; a command short on two objectives counts twice."""
    from agent.evaluation import FIDELITY_TOLERANCE

    each = np.array(result["shortfalls"], dtype=np.float64).reshape(-1, len(result["objectives"]))
    counts = (each > FIDELITY_TOLERANCE).sum(axis=0)
    return {name: int(n) for name, n in zip(result["objectives"], counts, strict=True)}


def run_eval(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        raise CLIError("--episodes must be at least 1")
    if args.settle < 0:
        raise CLIError("--settle must be at least 0")
    if args.settle_horizons is not None and args.settle_horizons < 0:
        raise CLIError("--settle-horizons must be at least 0")
    if args.settle_horizons and not args.settle:
        raise CLIError("--settle-horizons applies to a settled front: give --settle ROUNDS too")
    if args.settle and args.rewrite_front:
        raise CLIError(
            "--rewrite-front keeps the saved commands; a settled front asks others "
            "(train with --settle-rounds to save one)"
        )
    result = evaluate_checkpoint(args.checkpoint, args.episodes, args.seed, args.settle, args.settle_horizons)
    if args.rewrite_front:
        from agent.checkpoint import rewrite_front

        rewrite_front(args.checkpoint, result["points"], result["metrics"])
        logger.info("rewrote %s's front and metrics with these rollouts", args.checkpoint)
    if args.json:
        sys.stdout.write(json.dumps(result) + "\n")
        return 0
    from agent.evaluation import FIDELITY_TOLERANCE

    points, names = result["points"], result["objectives"]
    lines = [f"{result['env']}: {len(points)} commands"]
    missed = 0
    for p, each in zip(points, result["shortfalls"], strict=True):
        desired = ", ".join(f"{x:.2f}" for x in p["desired_return"])
        achieved = ", ".join(f"{x:.2f}" for x in p["achieved_return"])
        short = sorted(((v, name) for v, name in zip(each, names, strict=True) if v > FIDELITY_TOLERANCE), reverse=True)
        if short:
            missed += 1
            on = ", ".join(f"{name} {v:.0%}" for v, name in short)
            verdict = f"short by {short[0][0]:.0%} of a range ({on})"
        else:
            verdict = "delivered"
        lines.append(
            f"  desired ({desired}) in {p['desired_horizon']:.0f} steps -> achieved ({achieved}) "
            f"in {p['length']:.0f}: {verdict}"
        )
    if missed:
        counts = ", ".join(f"{name} {n}" for name, n in missed_by_objective(result).items() if n)
        lines.append(f"  {missed} of {len(points)} commands missed; short on {counts}")
    lines += [f"{k:>22}: {v:.6g}" if v is not None else f"{k:>22}: n/a" for k, v in result["metrics"].items()]
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


# --------------------------------------------------------------------------- main
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pcn",
        description="pcn-explorer: train continuous-action Pareto Conditioned Networks and explore "
        "their Pareto fronts in the browser.",
        epilog="Quick start: `pcn train --env ccdst-v0 --out checkpoints/my-ccdst`, then "
        "`pcn serve --checkpoints checkpoints` and open http://127.0.0.1:8000.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    add_train_parser(sub)
    add_eval_parser(sub)
    for entry in sorted(entry_points(group="pcn.commands"), key=lambda e: e.name):
        try:
            register = entry.load()
        except (ImportError, AttributeError) as exc:  # a missing optional part must not break the rest
            logger.warning("pcn %s is unavailable: %s", entry.name, exc)
            continue
        register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
    )
    from agent.checkpoint import CheckpointError

    started = time.perf_counter()
    try:
        return int(args.handler(args) or 0)
    except (CLIError, CheckpointError, FileNotFoundError) as exc:
        sys.stderr.write(f"pcn {args.command}: error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"pcn {args.command}: interrupted after {time.perf_counter() - started:.0f} s\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
