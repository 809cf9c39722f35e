"""`pcn compare`: this PCN against morl-baselines' PCN, CAPQL and PGMORL with one evaluator.

Every algorithm trains for the same number of environment steps on the same environment and seed,
then is evaluated the same way: each of its policies (a command for the PCNs, a weight vector for
CAPQL, an archive member for PGMORL) runs one undiscounted episode with deterministic actions
through `agent.rollout.rollout`, the achieved returns form the front, and `agent.metrics.indicators`
scores it with the environment's reference point and the same equally spaced weights.

Each result is one JSON file (schema: agent/results.py), `<out>/<env>/<algorithm>-seed<k>.json`, holding the front, the
indicators, the learning curve where there is one, wall time, steps per second, hyperparameters and
the exact command. Files already present are skipped, so a grid can be completed over several
invocations; nothing outlives the command that started it.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import logging
import math
import os
import random
import shlex
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import torch

import agent.envs as envs
from agent.buffer import distinct_non_dominated
from agent.commands import sample_evaluation_commands
from agent.config import preset_config
from agent.evaluation import Scorer, evaluate_commands, point_dicts, run_episode
from agent.results import ALGORITHM_LABELS as ALGORITHM_LABELS  # where the labels used to live
from agent.results import ResultFile, result_path, write_result

logger = logging.getLogger(__name__)

ALGORITHMS = ("pcn", "morl-pcn", "capql", "pgmorl", "pcn-sampled", "morl-pcn-sampled", "morl-pcn-best")
ENVIRONMENTS = (
    "ccdst-v0",
    "mo-lunar-lander-continuous-deterministic-v0",
    "mo-mountaincarcontinuous-deterministic-v0",
)
NUM_EVAL_WEIGHTS = 50  # expected utility, and CAPQL's evaluation weights
CURVE_POINTS = 10  # evaluations along training, where the algorithm can be paused
CURVE_METRICS = ("hypervolume", "expected_utility", "fidelity", "mean_shortfall")


@dataclass
class Result:
    points: list[dict[str, Any]]
    steps: int
    train_seconds: float
    hyperparameters: dict[str, Any]
    curve: list[dict[str, float]] = field(default_factory=list)
    extra_metrics: dict[str, float] = field(default_factory=dict)
    """Metrics the points alone do not give (this PCN's `buffer_fidelity` after settling its front)."""


class FixedPolicy:
    """Adapts a weight- or member-conditioned policy to the rollout generator's interface.

    The generator counts a command down; these policies ignore it and act on the observation alone.
    """

    continuous = True

    def __init__(
        self, act: Callable[[np.ndarray], np.ndarray], reward_dim: int, low: np.ndarray, high: np.ndarray
    ) -> None:
        self._act = act
        self.reward_dim = reward_dim
        self.max_return = np.full(reward_dim, np.inf, dtype=np.float32)
        self.low, self.high = low, high

    def act(self, observation: np.ndarray, desired_return: np.ndarray, desired_horizon: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            action = np.asarray(self._act(observation[0]), dtype=np.float32).reshape(1, -1)
        return np.clip(action, self.low, self.high)


class MorlPCNPolicy:
    """morl-baselines' PCN model acting greedily (its eval mode) on a command that counts down:
    the regressed action, clipped, or for discrete actions the most likely one."""

    def __init__(
        self, morl_agent: Any, max_return: np.ndarray, low: np.ndarray | None, high: np.ndarray | None
    ) -> None:
        self.continuous = bool(morl_agent.continuous_action)
        self.model = morl_agent.model
        self.reward_dim = int(morl_agent.reward_dim)
        self.max_return = np.asarray(max_return, dtype=np.float32)
        self.low, self.high = low, high

    def act(self, observation: np.ndarray, desired_return: np.ndarray, desired_horizon: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            out = self.model(
                torch.as_tensor(observation, dtype=torch.float32),
                torch.as_tensor(desired_return, dtype=torch.float32),
                torch.as_tensor(desired_horizon, dtype=torch.float32).reshape(-1, 1),
            )
        if not self.continuous:  # its log-softmax: the argmax is its eval mode's action
            return out.argmax(dim=-1).numpy()
        # Its environment clips the action itself; clip here so the fuel terms see what was applied.
        return np.clip(out.numpy(), self.low, self.high)


def evaluate_fixed(policies: list[tuple[dict[str, Any], FixedPolicy]], env: Any) -> list[dict[str, Any]]:
    """One episode per weight- or member-conditioned policy (the command it is handed is ignored)."""
    points = []
    for label, policy in policies:
        achieved, length = run_episode(policy, env, np.zeros(policy.reward_dim), 1, seed=0)
        points.append({**label, "achieved_return": [float(x) for x in achieved], "length": length})
    return points


def evaluate_pcn(policy: Any, env: Any, commands: list[tuple[np.ndarray, float]]) -> list[dict[str, Any]]:
    """One deterministic rollout from seed 0 per command; the points of a result file."""
    return point_dicts(evaluate_commands(policy, env, commands, [0]))


def _bounds(env: Any) -> tuple[np.ndarray, np.ndarray]:
    return env.action_space.low.astype(np.float32), env.action_space.high.astype(np.float32)


def _seeded(env: Any, seed: int) -> Any:
    """`env` with its reset and action-space draws seeded: morl-baselines' agents reset it without a
    seed and sample its action space for their warm-up actions, so unseeded runs of one seed differ."""
    env.reset(seed=seed)
    env.action_space.seed(seed)
    return env


def seeded_envs(env_id: str, seed: int) -> tuple[Any, Any]:
    """A morl-baselines agent's training environment (seeded) and evaluation environment, with the
    process-wide generators it draws from seeded too."""
    import mo_gymnasium as mo_gym

    env, eval_env = _seeded(mo_gym.make(env_id), seed), mo_gym.make(env_id)
    _seed_globals(seed)
    return env, eval_env


def _seed_globals(seed: int) -> None:
    """Seed the process-wide generators morl-baselines' agents draw from besides their own `seed`:
    CAPQL's replay buffer samples its batches with Python's `random.sample`, its PCN adds its
    continuous noise from numpy's global generator, and the networks start from torch's."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def _curve_entry(step: int, points: list[dict[str, Any]], env_id: str) -> dict[str, float]:
    metrics = _score(points, env_id)
    entry = {"step": float(step)}
    entry.update({k: metrics[k] for k in CURVE_METRICS if k in metrics})
    # a run of morl-baselines' agents can take hours and writes its file only at the end
    logger.info("%s, %d steps: %s", env_id, step, ", ".join(f"{k} {v:.4g}" for k, v in entry.items() if k != "step"))
    return entry


def _score(points: list[dict[str, Any]], env_id: str) -> dict[str, float]:
    """The indicators of a result's points; fidelity too where the points carry commands."""
    scorer = Scorer.for_env(env_id, num_weights=NUM_EVAL_WEIGHTS)
    achieved = np.array([p["achieved_return"] for p in points], dtype=np.float64)
    commanded = bool(points) and "desired_return" in points[0]
    desired = np.array([p["desired_return"] for p in points], dtype=np.float64) if commanded else None
    return scorer.score_returns(achieved, desired)


@contextlib.contextmanager
def _contained() -> Iterator[None]:
    """morl-baselines prints per iteration and writes ./weights/: run it in a scratch directory."""
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="pcn-compare-") as scratch, contextlib.redirect_stdout(io.StringIO()):
        os.chdir(scratch)
        try:
            yield
        finally:
            os.chdir(cwd)


# --------------------------------------------------------------------------- the four algorithms
def with_samples(
    commands: list[tuple[np.ndarray, float]], env_id: str, seed: int, samples: int
) -> list[tuple[np.ndarray, float]]:
    """The buffer's commands plus `samples` drawn around them by PCN's command rule (the same
    draw for both PCNs: seeded by the run's seed, this PCN's preset max_return and decrement)."""
    preset = preset_config(env_id)
    max_return = np.array(preset.max_return, dtype=np.float64)
    rng = np.random.default_rng([seed, samples])
    return commands + sample_evaluation_commands(commands, samples, rng, max_return, preset.horizon_decrement)


def run_pcn(env_id: str, seed: int, steps: int, samples: int = 0, overrides: dict[str, Any] | None = None) -> Result:
    from agent.callbacks import Callback
    from agent.pcn import PCNTrainer

    # evaluated as often as the other algorithms' curves unless a variant sets its own cadence
    fields = {"eval_every": max(steps // CURVE_POINTS, 1), **(overrides or {})}
    config = preset_config(env_id, total_timesteps=steps, seed=seed, **fields)
    preset_every = preset_config(env_id).eval_every
    if config.keep_best and config.eval_every != preset_every:
        # keep_best returns the best of the evaluations it sees, so the cadence is part of training
        logger.warning(
            "%s, seed %d: evaluating every %d steps, the preset's pcn train every %d; with keep_best the "
            "kept network may differ from pcn train's on the same seed (--pcn-set eval_every=%d matches it)",
            env_id,
            seed,
            config.eval_every,
            preset_every,
            preset_every,
        )
    curve: list[dict[str, float]] = []

    class CurveCallback(Callback):
        def on_evaluation(self, step: int, metrics: dict[str, float], points: list) -> None:
            curve.append({"step": float(step), **{k: metrics[k] for k in CURVE_METRICS if k in metrics}})

    trainer = PCNTrainer(config, [CurveCallback()])
    start = time.perf_counter()
    result = trainer.train()
    elapsed = time.perf_counter() - start
    commands = with_samples(trainer.evaluation_commands(), env_id, seed, samples)
    points = evaluate_pcn(trainer.policy, trainer.eval_env, commands)
    trainer.close()
    extra = {k: v for k, v in trainer.last_eval.items() if k.startswith("buffer_")}
    return Result(points, result.steps, elapsed, config.to_dict(), curve, extra)


def _morl_pcn_commands(morl: Any, limit: int) -> list[tuple[np.ndarray, float]]:
    """morl-baselines' PCN's commands, chosen by our rule: the distinct non-dominated returns of its buffer."""
    returns = np.array([e[2][0].reward for e in morl.experience_replay], dtype=np.float64)
    lengths = [len(e[2]) for e in morl.experience_replay]
    chosen = distinct_non_dominated(returns, lengths)
    return [(returns[i].astype(np.float32), float(lengths[i])) for i in chosen][:limit]


def run_morl_pcn(
    env_id: str, seed: int, steps: int, samples: int = 0, keep_best: bool = False, curve_points: int = CURVE_POINTS
) -> Result:
    """morl-baselines' PCN with this PCN's preset sizes. Every steps/curve_points steps its network
    is evaluated on its buffer's commands for the learning curve, with greedy rollouts on the
    evaluation environment (no random draws, so its training runs as it would without them). As
    shipped, those rollouts are not charged and their time is not counted, as CAPQL's curve's are
    not. With `keep_best`, the same device as this PCN's `keep_best`: the rollouts are charged to its
    step count, and the best evaluation by hypervolume (the later one on ties, the end's included) is
    the network and commands that are returned."""
    from morl_baselines.multi_policy.pcn.pcn import PCN

    preset = preset_config(env_id)  # the same scaling, max return and sizes as this PCN's preset
    hyper = {
        "learning_rate": preset.learning_rate,
        "batch_size": preset.batch_size,
        "hidden_dim": preset.hidden_dim,
        "noise": 0.1,
        "num_er_episodes": preset.num_er_episodes,
        "num_step_episodes": preset.num_step_episodes,
        "num_model_updates": preset.num_model_updates,
        "max_buffer_size": preset.max_buffer_size,
        "scaling_factor": preset.scaling_factor,
        "max_return": preset.max_return,
    }
    env, eval_env = seeded_envs(env_id, seed)
    morl = PCN(
        env,
        scaling_factor=np.array(hyper["scaling_factor"]),
        learning_rate=hyper["learning_rate"],
        batch_size=hyper["batch_size"],
        hidden_dim=hyper["hidden_dim"],
        noise=hyper["noise"],
        log=False,
        seed=seed,
        device="cpu",
    )
    low, high = _bounds(eval_env) if morl.continuous_action else (None, None)
    policy = MorlPCNPolicy(morl, np.array(hyper["max_return"]), low, high)
    best: tuple[float, dict[str, torch.Tensor], list[tuple[np.ndarray, float]]] | None = None
    curve: list[dict[str, float]] = []
    uncounted = 0.0  # seconds of the curve's evaluations where they are not charged

    def evaluate() -> None:
        nonlocal best, uncounted
        began = time.perf_counter()
        commands = _morl_pcn_commands(morl, preset.eval_max_points)
        points = evaluate_pcn(policy, eval_env, commands)
        if not keep_best:
            curve.append(_curve_entry(morl.global_step, points, env_id))
            uncounted += time.perf_counter() - began
            return
        morl.global_step += int(sum(p["length"] for p in points))
        entry = _curve_entry(morl.global_step, points, env_id)
        curve.append(entry)
        if best is None or entry["hypervolume"] >= best[0]:
            weights = {k: v.detach().clone() for k, v in morl.model.state_dict().items()}
            best = (entry["hypervolume"], weights, commands)

    if curve_points > 0:
        # called once per iteration, after its model updates and before it collects
        choose_commands = morl._choose_commands
        every = max(steps // curve_points, 1)
        next_eval = every

        def choose_and_evaluate(num_episodes: int) -> Any:
            nonlocal next_eval
            if morl.global_step >= next_eval:
                evaluate()
                next_eval += every
            return choose_commands(num_episodes)

        morl._choose_commands = choose_and_evaluate
    start = time.perf_counter()
    with _contained():
        morl.train(
            total_timesteps=steps,
            eval_env=eval_env,
            ref_point=envs.REF_POINTS[env_id],
            num_er_episodes=hyper["num_er_episodes"],
            num_step_episodes=hyper["num_step_episodes"],
            num_model_updates=hyper["num_model_updates"],
            max_return=np.array(hyper["max_return"]),
            max_buffer_size=hyper["max_buffer_size"],
        )
    if keep_best:
        evaluate()  # the last network is a candidate too
        assert best is not None
        _, weights, commands = best
        morl.model.load_state_dict(weights)
    else:
        commands = _morl_pcn_commands(morl, preset.eval_max_points)
    elapsed = time.perf_counter() - start - uncounted
    points = evaluate_pcn(policy, eval_env, with_samples(commands, env_id, seed, samples))
    if not keep_best and curve_points > 0:  # the curve ends on the returned network, as CAPQL's does
        curve.append(_curve_entry(morl.global_step, points[: len(commands)], env_id))  # the buffer's, first
    hyper = {**hyper, "keep_best": keep_best}
    return Result(points, int(morl.global_step), elapsed, hyper, curve)


CAPQL_HYPER = {
    "learning_rate": 3e-4,
    "batch_size": 128,
    "net_arch": [256, 256],
    "buffer_size": 1_000_000,
    "learning_starts": 1000,
    "gamma": 0.99,
}


def _capql_actor(capql: Any, weight: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    def act(observation: np.ndarray) -> np.ndarray:
        return np.asarray(capql.eval(observation, weight))

    return act


def run_capql(env_id: str, seed: int, steps: int) -> Result:
    from morl_baselines.multi_policy.capql.capql import CAPQL

    from agent.metrics import equally_spaced_weights

    env, eval_env = seeded_envs(env_id, seed)
    capql = CAPQL(env, log=False, seed=seed, device="cpu", **CAPQL_HYPER)
    low, high = _bounds(eval_env)
    weights = equally_spaced_weights(capql.reward_dim, NUM_EVAL_WEIGHTS)

    def front() -> list[dict[str, Any]]:
        policies = [
            ({"weight": [float(x) for x in w]}, FixedPolicy(_capql_actor(capql, w), capql.reward_dim, low, high))
            for w in weights
        ]
        return evaluate_fixed(policies, eval_env)

    curve, elapsed = [], 0.0
    chunk = max(steps // CURVE_POINTS, 1)
    with _contained():
        while capql.global_step < steps:  # train() resumes where it stopped: chunks leave time to evaluate
            start = time.perf_counter()
            capql.train(
                total_timesteps=min(chunk, steps - capql.global_step),
                eval_env=eval_env,
                ref_point=envs.REF_POINTS[env_id],
            )
            elapsed += time.perf_counter() - start
            curve.append(_curve_entry(capql.global_step, front(), env_id))
    return Result(front(), int(capql.global_step), elapsed, dict(CAPQL_HYPER), curve)


def pgmorl_hyper(steps: int) -> dict[str, Any]:
    """PGMORL spends steps_per_iteration * num_envs * pop_size steps per iteration and always runs its
    warm-up and one evolutionary phase; these sizes make that fit the budget."""
    per_iteration = 256 * 4 * 6
    iterations = max(steps // per_iteration, 2)
    return {
        "num_envs": 4,
        "pop_size": 6,
        "steps_per_iteration": 256,
        "warmup_iterations": iterations // 2,
        "evolutionary_iterations": max(iterations - iterations // 2, 1),
        "learning_rate": 3e-4,
        "gamma": 0.995,
        "net_arch": [64, 64],
    }


def run_pgmorl(env_id: str, seed: int, steps: int) -> Result:
    import mo_gymnasium as mo_gym
    from morl_baselines.multi_policy.pgmorl.pgmorl import PGMORL

    eval_env = mo_gym.make(env_id)
    reward_dim = int(eval_env.unwrapped.reward_space.shape[0])  # type: ignore[attr-defined]
    if reward_dim != 2:
        raise ValueError(f"morl-baselines' PGMORL supports two objectives; {env_id} has {reward_dim}")
    hyper = pgmorl_hyper(steps)
    _seed_globals(seed)
    origin = np.asarray(envs.REF_POINTS[env_id], dtype=np.float64)
    with _contained():
        pgmorl = PGMORL(env_id=env_id, origin=origin, log=False, seed=seed, device="cpu", **hyper)
        start = time.perf_counter()
        pgmorl.train(total_timesteps=steps, eval_env=eval_env, ref_point=origin)
        elapsed = time.perf_counter() - start
    low, high = _bounds(eval_env)
    policies = []
    for k, member in enumerate(pgmorl.archive.individuals):

        def act(obs: np.ndarray, member: Any = member) -> np.ndarray:
            return member.networks.actor_mean(torch.as_tensor(obs, dtype=torch.float32)[None])[0].numpy()

        label = {"member": k, "weight": [float(x) for x in np.asarray(member.weights)]}
        policies.append((label, FixedPolicy(act, reward_dim, low, high)))
    return Result(evaluate_fixed(policies, eval_env), int(pgmorl.global_step), elapsed, hyper)


# `-sampled`: the same training, evaluated on the buffer's commands plus SAMPLED_COMMANDS drawn
# around them by PCN's own command rule (see `with_samples`), for both PCNs alike.
SAMPLED_COMMANDS = 100
PCN_ALGORITHMS = ("pcn", "pcn-sampled")
"""The algorithms that are this PCN, which `--pcn-set` can configure."""
RUNNERS: dict[str, Callable[[str, int, int], Result]] = {
    "pcn": run_pcn,
    "morl-pcn": run_morl_pcn,
    "pcn-sampled": lambda env_id, seed, steps: run_pcn(env_id, seed, steps, SAMPLED_COMMANDS),
    "morl-pcn-sampled": lambda env_id, seed, steps: run_morl_pcn(env_id, seed, steps, SAMPLED_COMMANDS),
    "morl-pcn-best": lambda env_id, seed, steps: run_morl_pcn(env_id, seed, steps, keep_best=True),
    "capql": run_capql,
    "pgmorl": run_pgmorl,
}


# --------------------------------------------------------------------------- files
def supported(algorithm: str, env_id: str) -> bool:
    return not (algorithm == "pgmorl" and env_id.startswith("mo-lunar-lander"))


def run_one(
    algorithm: str,
    env_id: str,
    seed: int,
    steps: int,
    out: Path,
    command: str,
    overrides: dict[str, Any] | None = None,
    name: str | None = None,
) -> Path:
    """Run one algorithm on one seed and write its result file. With `overrides` (this PCN only)
    the preset's fields are changed and the result is filed under `name`."""
    torch.set_num_threads(1)
    if overrides:
        samples = SAMPLED_COMMANDS if algorithm == "pcn-sampled" else 0
        result = run_pcn(env_id, seed, steps, samples, overrides)
    else:
        result = RUNNERS[algorithm](env_id, seed, steps)
    algorithm = name or algorithm
    metrics = {**_score(result.points, env_id), **result.extra_metrics}
    payload = {
        "algorithm": algorithm,
        "env": env_id,
        "seed": seed,
        "budget": steps,
        "steps": result.steps,
        "train_seconds": result.train_seconds,
        "steps_per_second": result.steps / max(result.train_seconds, 1e-9),
        "metrics": {k: (v if math.isfinite(v) else None) for k, v in metrics.items()},
        "ref_point": [float(x) for x in envs.REF_POINTS[env_id]],
        "num_eval_weights": NUM_EVAL_WEIGHTS,
        "points": result.points,
        "curve": result.curve,
        "hyperparameters": result.hyperparameters,
        "command": command,
        "versions": {n: metadata.version(n) for n in ("pcn-explorer", "morl-baselines", "torch")},
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    # validated against the schema the readers use (agent/results.py) before anything is written
    return write_result(result_path(out, algorithm, env_id, seed), ResultFile.model_validate(payload))


def _csv(text: str) -> list[str]:
    return [part.strip() for part in text.split(",") if part.strip()]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "compare",
        help="train and evaluate this PCN and its peers with one evaluator",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--algorithms",
        type=_csv,
        default=list(ALGORITHMS[:4]),
        help=f"comma-separated, of {ALGORITHMS} (default: the first four)",
    )
    p.add_argument("--envs", type=_csv, default=list(ENVIRONMENTS), help="comma-separated environment ids")
    p.add_argument("--seeds", type=lambda s: [int(x) for x in _csv(s)], default=[0, 1, 2])
    p.add_argument("--steps", type=int, default=100_000, help="environment steps per run, the same for all")
    p.add_argument("--out", type=Path, default=Path("docs/results/data"), help="folder of result files")
    p.add_argument("--force", action="store_true", help="re-run results that already exist")
    p.add_argument(
        "--pcn-set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="change a PCNConfig field of this PCN's preset (repeatable; VALUE is JSON, e.g. "
        'action_head="bins" or normalize_observations=true); needs --name',
    )
    p.add_argument("--name", help="the algorithm name the results of a --pcn-set variant are filed under")
    p.set_defaults(handler=run_compare)


def parse_pcn_overrides(pairs: list[str]) -> dict[str, Any]:
    """`FIELD=VALUE` pairs as PCNConfig overrides; VALUE is JSON, or a plain string where it is not."""
    import dataclasses
    import json

    from agent.config import PCNConfig

    fields = {f.name for f in dataclasses.fields(PCNConfig)}
    overrides: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or key not in fields:
            raise ValueError(f"--pcn-set {pair!r}: expected FIELD=VALUE with FIELD a PCNConfig field")
        try:
            overrides[key] = json.loads(text)
        except ValueError:
            overrides[key] = text
    return overrides


def run_compare(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from agent.cli import CLIError

    unknown = [a for a in args.algorithms if a not in ALGORITHMS]
    if unknown:
        raise CLIError(f"unknown algorithms {unknown}; choose from {ALGORITHMS}")
    if args.steps < 1:
        raise CLIError("--steps must be positive")
    try:
        overrides = parse_pcn_overrides(args.pcn_set)
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    if overrides and (not args.name or any(a not in PCN_ALGORITHMS for a in args.algorithms)):
        raise CLIError(f"--pcn-set changes this PCN only: give --name and --algorithms from {PCN_ALGORITHMS}")
    if args.name and (not overrides or args.name in ALGORITHMS):
        raise CLIError("--name files a --pcn-set variant and must not be one of the algorithms' own names")
    for env_id in args.envs:
        try:
            envs.require_registered_env_id(env_id)  # one line naming close matches, before any run
        except ValueError as exc:
            raise CLIError(str(exc)) from None
        if env_id not in envs.REF_POINTS:
            raise CLIError(f"{env_id}: no documented reference point, so no comparable hypervolume")
    jobs = [(a, e, s) for e in args.envs for a in args.algorithms for s in args.seeds if supported(a, e)]

    def filed_as(algorithm: str) -> str:
        if not overrides:
            return algorithm
        return args.name if algorithm == "pcn" else f"{args.name}-sampled"

    todo = [job for job in jobs if args.force or not result_path(args.out, filed_as(job[0]), *job[1:]).exists()]
    sys.stdout.write(f"{len(jobs)} results wanted, {len(jobs) - len(todo)} present, {len(todo)} to run\n")
    for algorithm, env_id, seed in tqdm(todo, unit="run"):
        command = (
            f"pcn compare --algorithms {algorithm} --envs {env_id} --seeds {seed} --steps {args.steps} "
            f"--out {shlex.quote(str(args.out))}"
        )
        if overrides:
            command += "".join(f" --pcn-set {shlex.quote(pair)}" for pair in args.pcn_set) + f" --name {args.name}"
        started = time.perf_counter()
        path = run_one(algorithm, env_id, seed, args.steps, args.out, command, overrides, filed_as(algorithm))
        logger.info("%s %s seed %d: %.0f s -> %s", algorithm, env_id, seed, time.perf_counter() - started, path)
    return 0
