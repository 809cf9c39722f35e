"""The `pcn` command: train, evaluate, and (through plugins) serve, sweep, compare and view.

`agent/` never imports `server/`: the server registers its subcommands (`serve`, `viser`) through
the `pcn.commands` entry-point group, which this module discovers at start-up.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import shlex
import signal
import sys
import time
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

import numpy as np

from agent.config import NOISE_STRATEGIES, PRESETS, PCNConfig, preset_config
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
def add_train_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train a PCN and write a checkpoint folder",
        description="Train a PCN on an environment and write a checkpoint folder. Every run is also "
        "recorded in the run store, which `pcn serve` reads for live monitoring. Presets exist for "
        + ", ".join(sorted(PRESETS))
        + "; any flag overrides its preset value.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--env", default="ccdst-v0", help="Gymnasium id of the environment")
    p.add_argument("--steps", type=int, help="environment steps to train for (preset value if omitted)")
    p.add_argument("--seed", type=int, default=0, help="seed of every random number")
    p.add_argument("--out", type=Path, required=True, help="checkpoint folder to write")
    p.add_argument("--store", type=Path, default=DEFAULT_STORE, help="run store (SQLite) to record the run in")
    p.add_argument("--no-store", action="store_true", help="do not record the run in a run store")
    p.add_argument("--run-id", help="id of the run in the store (default: a fresh one)")
    p.add_argument("--config", type=Path, help="JSON or YAML file of PCNConfig fields (flags override it)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    h = p.add_argument_group("hyperparameters (named as in morl-baselines)")
    h.add_argument("--learning-rate", type=float)
    h.add_argument("--batch-size", type=int)
    h.add_argument("--hidden-dim", type=int)
    h.add_argument(
        "--num-er-episodes",
        type=int,
        help="random warm-up episodes; also the top episodes commands are drawn from",
    )
    h.add_argument("--num-step-episodes", type=int, help="episodes per iteration (= parallel environments)")
    h.add_argument("--num-model-updates", type=int, help="gradient steps per iteration")
    h.add_argument("--max-buffer-size", type=int, help="episodes kept in the buffer")
    h.add_argument("--gamma", type=float)
    h.add_argument("--max-return", type=_floats, help="per-objective cap of desired returns, e.g. 0,6")
    h.add_argument("--scaling-factor", type=_floats, help="per-objective command scaling, horizon last")
    h.add_argument("--horizon-decrement", type=float)
    h.add_argument("--sample-by", choices=("episode", "step"), help="draw updates per episode or per stored step")
    h.add_argument(
        "--front-fraction", type=float, help="share of each batch drawn from the non-dominated episodes (0: off)"
    )
    h.add_argument("--ema-decay", type=float, help="moving average of the weights that acts and is saved (0: off)")
    h.add_argument(
        "--tanh",
        dest="tanh_output",
        action=argparse.BooleanOptionalAction,
        help="bound actions with tanh (default where the Box is finite); --no-tanh: unbounded linear head",
    )
    h.add_argument(
        "--command-per-episode",
        dest="command_per_episode",
        action=argparse.BooleanOptionalAction,
        help="each episode of an iteration gets its own command (default); --no-command-per-episode: one "
        "command for the whole iteration, as the original PCN",
    )
    h.add_argument(
        "--clip-targets",
        dest="clip_targets",
        action=argparse.BooleanOptionalAction,
        help="regress on the executed (clipped) actions (default); --no-clip-targets: on the noisy actions "
        "before clipping, as morl-baselines does",
    )
    e = p.add_argument_group("exploration (thesis appendix A)")
    e.add_argument("--noise-strategy", choices=NOISE_STRATEGIES)
    e.add_argument("--noise-start", type=float, help="noise ratio at step 0 (units of half the action range)")
    e.add_argument("--exploration-cutoff", type=int, help="step where the linear decay reaches the floor (0: constant)")
    e.add_argument("--min-exploration-ratio", type=float, help="floor of the decayed ratio")
    e.add_argument("--noise-beta", type=float, help="spectral exponent of pink noise (1 pink, 2 red)")
    e.add_argument("--random-episodes-noise", choices=("uniform", "pink"), help="warm-up actions")
    v = p.add_argument_group("evaluation")
    v.add_argument("--eval-every", type=int, help="steps between evaluations (0: at the end only)")
    v.add_argument("--eval-max-points", type=int, help="most commands evaluated")
    v.add_argument(
        "--eval-command-samples",
        type=int,
        help="extra commands per evaluation, drawn as in training; new non-dominated results join the front",
    )
    v.add_argument(
        "--keep-best",
        action=argparse.BooleanOptionalAction,
        help="return the best evaluation's policy and front, not the last (evaluation steps count)",
    )
    v.add_argument("--ref-point", type=_floats, help="hypervolume reference point")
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
    flags = {
        "total_timesteps": args.steps,
        "seed": args.seed,
        "learning_rate": args.learning_rate,
        "batch_size": args.batch_size,
        "hidden_dim": args.hidden_dim,
        "num_er_episodes": args.num_er_episodes,
        "num_step_episodes": args.num_step_episodes,
        "num_model_updates": args.num_model_updates,
        "max_buffer_size": args.max_buffer_size,
        "gamma": args.gamma,
        "max_return": args.max_return,
        "scaling_factor": args.scaling_factor,
        "horizon_decrement": args.horizon_decrement,
        "ema_decay": args.ema_decay,
        "sample_by": args.sample_by,
        "front_fraction": args.front_fraction,
        "tanh_output": args.tanh_output,
        "clip_targets": args.clip_targets,
        "command_per_episode": args.command_per_episode,
        "noise_strategy": args.noise_strategy,
        "noise_start": args.noise_start,
        "exploration_cutoff": args.exploration_cutoff,
        "min_exploration_ratio": args.min_exploration_ratio,
        "noise_beta": args.noise_beta,
        "random_episodes_noise": args.random_episodes_noise,
        "eval_every": args.eval_every,
        "eval_max_points": args.eval_max_points,
        "eval_command_samples": args.eval_command_samples,
        "keep_best": args.keep_best,
        "ref_point": args.ref_point,
    }
    overrides.update({k: v for k, v in flags.items() if v is not None})
    try:
        return preset_config(args.env, **overrides)
    except (TypeError, ValueError) as exc:
        raise CLIError(str(exc)) from None


class ProgressCallback:
    """A tqdm bar over environment steps showing steps/s, hypervolume and loss."""

    def __init__(self, total: int, enabled: bool) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=total, unit="step", disable=not enabled, dynamic_ncols=True)
        self.hv = math.nan
        self.last = 0

    def on_train_start(self, trainer: Any) -> None:
        pass

    def on_iteration(self, trainer: Any, step: int, metrics: dict[str, float]) -> None:
        self.bar.update(min(step, self.bar.total) - self.last)
        self.last = min(step, self.bar.total)
        self.bar.set_postfix(hv=f"{self.hv:.4g}", loss=f"{metrics['loss']:.3g}", refresh=False)

    def on_evaluation(self, trainer: Any, step: int, metrics: dict[str, float], points: list) -> None:
        self.hv = metrics.get("hypervolume", math.nan)

    def on_train_end(self, trainer: Any, status: str) -> None:
        self.bar.close()


def run_train(args: argparse.Namespace) -> int:
    from agent.callbacks import StoreCallback
    from agent.pcn import PCNTrainer
    from agent.store import RunStore

    config = config_from_args(args)
    command = "pcn " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    callbacks: list[Any] = [ProgressCallback(config.total_timesteps, not args.no_progress)]
    store = run_id = None
    if not args.no_store:
        store = RunStore(args.store)
        run_id = store.create_run(config.env_id, config.to_dict(), run_id=args.run_id)
        callbacks.append(StoreCallback(store, run_id))
        logger.info("run %s recorded in %s", run_id, args.store)
    try:
        trainer = PCNTrainer(config, callbacks, command=command)
    except (TypeError, ValueError) as exc:
        if store and run_id:
            store.finish_run(run_id, "failed", error=str(exc))
        raise CLIError(str(exc)) from None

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
    p.set_defaults(handler=run_eval)


def evaluate_checkpoint(path: Path, episodes: int, seed: int) -> dict[str, Any]:
    """The points and metrics `pcn eval --json` prints: every command of the checkpoint's front
    rolled out `episodes` times (seeds seed, seed + 1, ...), scored with fidelity included."""
    import agent.envs as envs
    from agent.checkpoint import load_checkpoint
    from agent.evaluation import Scorer, evaluate_commands, point_dicts

    checkpoint = load_checkpoint(path)
    meta = checkpoint.meta
    commands = [(np.array(p.desired_return), p.desired_horizon) for p in checkpoint.front.points]
    env = checkpoint.make_env()
    try:
        points = evaluate_commands(checkpoint.policy, env, commands, [seed + k for k in range(episodes)])
    finally:
        env.close()
    scorer = Scorer(np.array(meta.ref_point), meta.config.get("num_eval_weights", 50), envs.known_front(meta.env.id))
    metrics = scorer.score(points)
    return {
        "checkpoint": str(path),
        "env": meta.env.id,
        "points": point_dicts(points),
        "metrics": {k: (v if math.isfinite(v) else None) for k, v in metrics.items()},
    }


def run_eval(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        raise CLIError("--episodes must be at least 1")
    result = evaluate_checkpoint(args.checkpoint, args.episodes, args.seed)
    if args.json:
        sys.stdout.write(json.dumps(result) + "\n")
        return 0
    from agent.evaluation import FIDELITY_TOLERANCE, command_shortfall, objective_range

    points = result["points"]
    lines = [f"{result['env']}: {len(points)} commands"]
    desired_returns = np.array([p["desired_return"] for p in points], dtype=np.float64)
    value_range = objective_range(desired_returns) if len(points) else np.ones(0)
    for p in points:
        desired = ", ".join(f"{x:.2f}" for x in p["desired_return"])
        achieved = ", ".join(f"{x:.2f}" for x in p["achieved_return"])
        worst = float(command_shortfall(p["desired_return"], p["achieved_return"], value_range).max())
        verdict = "delivered" if worst <= FIDELITY_TOLERANCE else f"short by {worst:.0%} of a range"
        lines.append(
            f"  desired ({desired}) in {p['desired_horizon']:.0f} steps -> achieved ({achieved}) "
            f"in {p['length']:.0f}: {verdict}"
        )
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
