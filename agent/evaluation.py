"""Evaluation, in one place: roll commands out through the one rollout generator and score the front.

Every evaluator of this project goes through here: the trainer's periodic evaluation, `pcn eval`,
`pcn compare` (both PCNs, and the weight- or member-conditioned baselines, which get a dummy
command), the server's REST rollouts and the viser view. Each returns `FrontPoint`s (the model
checkpoint's front.json stores) and scores them with one `Scorer`, which holds the environment's
reference point, evaluation weights and known front, so no caller looks them up on its own.

Besides the usual indicators (`agent.metrics.indicators`) a conditioned policy has one more:
**fidelity**, whether it delivers what it is asked. For each evaluated command the *shortfall* on
objective k is how far the achieved return falls below the desired one, divided by that objective's
range (exceeding the command costs nothing):

    shortfall_k = max(0, desired_k - achieved_k) / range_k

A command is *delivered* when every objective's shortfall is at most the tolerance (5%).
`fidelity` is the share of commands delivered, `mean_shortfall` the mean over commands of their
worst objective's shortfall. The range of an objective is the spread (max - min) of the desired
returns of the commands evaluated together (the front's extent on that objective); where every
command asks the same value it is that value's magnitude (1 where that is 0), so a single command
is still judged on a sensible scale.

A front can also be *settled* on what the policy delivers (`settle_commands`): a command it misses
is replaced, where one is found, by a nearby command it delivers, with the same trade-off or with
the front's hypervolume no smaller. Fidelity on the buffer's own commands asks whether the policy
repeats the buffer's episodes (exploring ones, in training); fidelity on a settled front asks
whether the trade-offs the front offers are ones the policy delivers when asked, which is what a
person clicking a point of it gets.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from agent.checkpoint import FrontPoint
from agent.metrics import hypervolume, indicators
from agent.model import ActingPolicy
from agent.rollout import rollout, rollout_batch, validate_command

Command = tuple[np.ndarray, float]
"""A desired return vector and a desired horizon."""

FIDELITY_TOLERANCE = 0.05
"""Largest normalised shortfall on any objective for which a command counts as delivered."""


# --------------------------------------------------------------------------- rolling out
def run_episode(
    policy: ActingPolicy,
    env: gym.Env,
    desired_return: np.ndarray,
    desired_horizon: float,
    seed: int | None = None,
    max_steps: int | None = None,
) -> tuple[np.ndarray, int]:
    """One whole rollout through the rollout generator: (achieved return, length)."""
    accrued = np.zeros(policy.reward_dim)
    length = 0
    for record in rollout(policy, env, desired_return, desired_horizon, seed=seed, max_steps=max_steps):
        accrued, length = record.accrued_return, record.t + 1
    return np.asarray(accrued, dtype=np.float64), length


@dataclass
class Trajectory:
    """One rollout's steps: the observations acted on, the actions taken and the rewards, (T, ...)."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray


def run_episodes(
    policy: ActingPolicy,
    envs: Sequence[gym.Env],
    jobs: Sequence[tuple[np.ndarray, float, int | None]],
    max_steps: int | None = None,
    trajectories: list[Trajectory] | None = None,
) -> list[tuple[np.ndarray, int]]:
    """`run_episode` for each (desired return, desired horizon, seed) job, up to `len(envs)` of them at
    a time in lock-step through `rollout_batch` (one policy call per step for the episodes still
    running). Each result is exactly what `run_episode` gives the job on one of the environments.
    Given a `trajectories` list, each job's steps are appended to it, in the order of the jobs."""
    if not envs:
        raise ValueError("run_episodes needs at least one environment")
    commands = [validate_command(desired, horizon, policy.reward_dim) for desired, horizon, _ in jobs]
    results: list[tuple[np.ndarray, int]] = []
    for start in range(0, len(jobs), len(envs)):
        chunk = range(start, min(start + len(envs), len(jobs)))
        finished: dict[int, tuple[np.ndarray, int]] = {}
        steps: dict[int, list[Any]] = {i: [] for i in range(len(chunk))}
        batch = rollout_batch(
            policy, envs[: len(chunk)], [commands[j] for j in chunk], [jobs[j][2] for j in chunk], max_steps
        )
        for records in batch:
            for i, record in records:
                if trajectories is not None:
                    steps[i].append(record)
                if record.done:
                    finished[i] = (np.asarray(record.accrued_return, dtype=np.float64), record.t + 1)
        results += [finished[i] for i in range(len(chunk))]
        if trajectories is not None:
            for i in range(len(chunk)):
                trajectories.append(
                    Trajectory(
                        np.stack([r.observation for r in steps[i]]).astype(np.float32),
                        np.stack([np.asarray(r.action) for r in steps[i]]),
                        np.stack([np.asarray(r.reward, dtype=np.float64) for r in steps[i]]),
                    )
                )
    return results


def _front_point(
    desired_return: np.ndarray, desired_horizon: float, episodes: list[tuple[np.ndarray, int]]
) -> FrontPoint:
    achieved = [[float(x) for x in achieved] for achieved, _ in episodes]
    return FrontPoint(
        desired_return=[float(x) for x in desired_return],
        desired_horizon=float(desired_horizon),
        achieved_returns=achieved,
        achieved_return=[float(x) for x in np.mean(achieved, axis=0)],
        length=float(np.mean([length for _, length in episodes])),
    )


def evaluate_command(
    policy: ActingPolicy,
    env: gym.Env,
    desired_return: np.ndarray,
    desired_horizon: float,
    seeds: Sequence[int | None],
    max_steps: int | None = None,
) -> FrontPoint:
    """Roll one command out once per seed; the point holds every achieved return and their mean."""
    if not seeds:
        raise ValueError("evaluate_command needs at least one seed")
    episodes = [run_episode(policy, env, desired_return, desired_horizon, seed, max_steps) for seed in seeds]
    return _front_point(desired_return, desired_horizon, episodes)


def evaluate_commands(
    policy: ActingPolicy,
    env: gym.Env | Sequence[gym.Env],
    commands: Sequence[Command],
    seeds: Sequence[Sequence[int | None]] | Sequence[int | None],
    max_steps: int | None = None,
    trajectories: list[Trajectory] | None = None,
) -> list[FrontPoint]:
    """One `FrontPoint` per command. `seeds` is either one list of seeds used for every command
    (`[0]`: one rollout from seed 0 each, as `pcn compare` does) or one list per command. Given
    several environments, the rollouts run that many at a time in lock-step (`run_episodes`), with
    the same results as one after the other on one. Given a `trajectories` list, every rollout's
    steps are appended to it (command by command, seed by seed)."""
    per_command = _seeds_per_command(seeds, len(commands))
    if trajectories is not None and isinstance(env, gym.Env):
        env = [env]  # the lock-step path records the steps; on one environment it is the same rollouts
    if isinstance(env, gym.Env):
        return [
            evaluate_command(policy, env, desired_return, desired_horizon, command_seeds, max_steps)
            for (desired_return, desired_horizon), command_seeds in zip(commands, per_command, strict=True)
        ]
    for command_seeds in per_command:
        if not command_seeds:
            raise ValueError("evaluate_command needs at least one seed")
    jobs = [
        (desired_return, desired_horizon, seed)
        for (desired_return, desired_horizon), command_seeds in zip(commands, per_command, strict=True)
        for seed in command_seeds
    ]
    episodes = iter(run_episodes(policy, env, jobs, max_steps, trajectories))
    return [
        _front_point(desired_return, desired_horizon, [next(episodes) for _ in command_seeds])
        for (desired_return, desired_horizon), command_seeds in zip(commands, per_command, strict=True)
    ]


def _seeds_per_command(
    seeds: Sequence[Sequence[int | None]] | Sequence[int | None], count: int
) -> list[list[int | None]]:
    if len(seeds) > 0 and all(isinstance(s, Sequence) for s in seeds):
        nested = [list(s) for s in seeds]  # type: ignore[arg-type]
        if len(nested) != count:
            raise ValueError(f"{len(nested)} seed lists for {count} commands")
        return nested
    flat: list[int | None] = [s for s in seeds if not isinstance(s, Sequence)]
    return [list(flat) for _ in range(count)]


# --------------------------------------------------------------------------- fidelity
def objective_range(desired_returns: np.ndarray) -> np.ndarray:
    """Per objective, the scale shortfalls are measured on: the spread of the desired returns, or
    where they do not spread, the magnitude of the one value asked (1 where that is 0)."""
    desired = np.atleast_2d(np.asarray(desired_returns, dtype=np.float64))
    spread = np.ptp(desired, axis=0)
    magnitude = np.abs(desired).max(axis=0)
    fallback = np.where(magnitude > 0, magnitude, 1.0)
    return np.where(spread > 0, spread, fallback)


def command_shortfall(desired_return: np.ndarray, achieved_return: np.ndarray, value_range: np.ndarray) -> np.ndarray:
    """Per objective, how far the achieved return falls below the desired one, as a share of the
    objective's range (0 where the command is met or exceeded). Works on single points or batches."""
    desired = np.asarray(desired_return, dtype=np.float64)
    achieved = np.asarray(achieved_return, dtype=np.float64)
    scale = np.asarray(value_range, dtype=np.float64)
    if np.any(scale <= 0) or not np.all(np.isfinite(scale)):
        raise ValueError(f"objective ranges must be positive and finite, got {scale}")
    return np.maximum(desired - achieved, 0.0) / scale


def shortfalls(
    desired_returns: np.ndarray, achieved_returns: np.ndarray, value_range: np.ndarray | None = None
) -> np.ndarray:
    """Each command's normalised shortfall on each objective, shape (commands, objectives), on the
    ranges of the commands themselves unless `value_range` is given."""
    desired = np.atleast_2d(np.asarray(desired_returns, dtype=np.float64))
    achieved = np.atleast_2d(np.asarray(achieved_returns, dtype=np.float64))
    if desired.shape != achieved.shape:
        raise ValueError(f"desired {desired.shape} and achieved {achieved.shape} returns differ in shape")
    if desired.shape[0] == 0:
        return np.zeros((0, desired.shape[1]))
    scale = objective_range(desired) if value_range is None else np.asarray(value_range, dtype=np.float64)
    return command_shortfall(desired, achieved, scale)


def worst_shortfalls(
    desired_returns: np.ndarray, achieved_returns: np.ndarray, value_range: np.ndarray | None = None
) -> np.ndarray:
    """Each command's largest normalised shortfall over its objectives (ranges from the commands
    themselves unless `value_range` is given); a command is delivered where it is within tolerance."""
    return shortfalls(desired_returns, achieved_returns, value_range).max(axis=1, initial=0.0)


def fidelity(
    desired_returns: np.ndarray,
    achieved_returns: np.ndarray,
    value_range: np.ndarray | None = None,
    tolerance: float = FIDELITY_TOLERANCE,
) -> dict[str, float]:
    """`fidelity` (share of commands delivered within `tolerance` on every objective) and
    `mean_shortfall` (mean of each command's worst normalised shortfall) of a set of commands."""
    worst = worst_shortfalls(desired_returns, achieved_returns, value_range)
    if worst.size == 0:
        return {"fidelity": float("nan"), "mean_shortfall": float("nan")}
    return {"fidelity": float(np.mean(worst <= tolerance)), "mean_shortfall": float(np.mean(worst))}


def nearby_horizons(horizon: float, count: int) -> list[float]:
    """The first `count` horizons near `horizon` that settling tries (`settle_commands`): a step of
    2% of it (at least one time step) either way, the longer first, then two steps, ...; none below
    one step, and none twice."""
    step = max(1.0, float(round(0.02 * horizon)))
    near: list[float] = []
    k = 1
    while len(near) < count:  # the longer horizon always counts, so this ends
        near.extend(candidate for candidate in (horizon + k * step, horizon - k * step) if candidate >= 1.0)
        k += 1
    return near[:count]


def settle_commands(
    policy: ActingPolicy,
    env: gym.Env | Sequence[gym.Env],
    commands: Sequence[Command],
    points: Sequence[FrontPoint],
    seeds: Callable[[int], Sequence[Sequence[int | None]] | Sequence[int | None]],
    rounds: int,
    tolerance: float = FIDELITY_TOLERANCE,
    trajectories: list[Trajectory] | None = None,
    ref_point: np.ndarray | None = None,
    horizons: int = 0,
) -> tuple[list[Command], list[FrontPoint], int]:
    """Settle a front on what the policy delivers. `points` are the rollouts of `commands`. Each
    round judges every command as `fidelity` judges it (on the ranges of the commands as they stand
    then) and tries another one for each it misses, the missed ones together, up to `rounds` tries
    a command: its command lowered to within half the tolerance of what its rollout achieved
    (objectives it met keep their value, the horizon stays), then lowered to exactly that, then the
    return and length the previous try achieved. A try is taken where it is delivered *and* either
    its outcome falls short of the command's first outcome by at most the tolerance on every
    objective (the same trade-off) or, given `ref_point`, the hypervolume of the front's outcomes
    with it in place is at least what it was (another trade-off, where that loses nothing: a
    dominated crash for a dominated crash). So settling gives up no trade-off beyond the tolerance
    (a missed landing whose achieved return, asked again, crashes stays a missed landing); a
    command no try settles stays as it was.

    With `horizons`, before those rounds each missed command is first asked *as it is*, its desired
    return unchanged, at up to `horizons` nearby horizons (`nearby_horizons`: 2% of the horizon either
    way, at least one step, then twice that, ...), the missed ones together, one horizon a round; the
    first delivered is taken by the same rule. A chaotic task's outcome swings with the horizon the
    network is given (the lander lands at some horizons near a landing command's and crashes at
    others), so this finds the front's own trade-off where lowering would give it up.

    A deterministic policy in a deterministic environment does again what it did, so a settled
    command is one it delivers whenever it is asked; on a stochastic one a try is one draw.
    `seeds(n)` gives the seeds of n rollouts (as `evaluate_commands` takes them). Returns the
    commands, their points (each the rollout of its command) and the environment steps the tries
    took."""
    if rounds < 0:
        raise ValueError(f"rounds must be >= 0, got {rounds}")
    if horizons < 0:
        raise ValueError(f"horizons must be >= 0, got {horizons}")
    if len(commands) != len(points):
        raise ValueError(f"{len(points)} points for {len(commands)} commands")
    settled, outcomes, spent = list(commands), list(points), 0
    first = [np.asarray(p.achieved_return, dtype=np.float64) for p in points]
    tried = [0] * len(points)
    last: dict[int, FrontPoint] = {}

    def hypervolume_holds(i: int, outcome: np.ndarray) -> bool:
        if ref_point is None:
            return False
        current = np.array([p.achieved_return for p in outcomes], dtype=np.float64)
        swapped = current.copy()
        swapped[i] = outcome
        return hypervolume(swapped, ref_point) >= hypervolume(current, ref_point)

    def delivered(asked: np.ndarray, outcome: np.ndarray, scale: np.ndarray) -> bool:
        return bool(np.all(command_shortfall(asked, outcome, scale) <= tolerance))

    def roll(tries: list[Command]) -> list[FrontPoint]:
        nonlocal spent
        fresh = evaluate_commands(policy, env, tries, seeds(len(tries)), trajectories=trajectories)
        spent += round(sum(p.length * len(p.achieved_returns) for p in fresh))
        return fresh

    def take(i: int, command: Command, point: FrontPoint, scale: np.ndarray) -> bool:
        """Put the try in command i's place where the rule above allows it."""
        outcome = np.asarray(point.achieved_return, dtype=np.float64)
        keeps = delivered(command[0], outcome, scale) and (
            delivered(first[i], outcome, scale) or hypervolume_holds(i, outcome)
        )
        if keeps:
            settled[i], outcomes[i] = command, point
        return keeps

    if horizons and outcomes:
        # the desired returns stay as they are in this phase, and so do the ranges they are judged on
        desired = np.array([p.desired_return for p in outcomes], dtype=np.float64)
        scale = objective_range(desired)
        pending = {
            i: nearby_horizons(float(settled[i][1]), horizons)
            for i in range(len(outcomes))
            if not delivered(desired[i], np.asarray(outcomes[i].achieved_return, dtype=np.float64), scale)
        }
        for k in range(horizons):
            if not pending:
                break
            asking = list(pending)  # nearby_horizons gives each exactly `horizons`
            at = [(np.array(settled[i][0], dtype=np.float64), pending[i][k]) for i in asking]
            for i, command, point in zip(asking, at, roll(at), strict=True):
                if take(i, command, point, scale):
                    del pending[i]

    for _ in range(rounds):
        if not outcomes:
            break
        desired = np.array([p.desired_return for p in outcomes], dtype=np.float64)
        achieved = np.array([p.achieved_return for p in outcomes], dtype=np.float64)
        scale = objective_range(desired)
        missed = [
            i for i in range(len(outcomes)) if tried[i] < rounds and not delivered(desired[i], achieved[i], scale)
        ]
        if not missed:
            break
        tries: list[Command] = []
        for i in missed:
            if tried[i] < 2:
                margin = 0.5 * tolerance * scale if tried[i] == 0 else 0.0
                tries.append((np.minimum(desired[i], achieved[i] + margin), float(settled[i][1])))
            else:
                previous = last.get(i, outcomes[i])
                tries.append((np.asarray(previous.achieved_return, dtype=np.float64), max(float(previous.length), 1.0)))
        for i, command, point in zip(missed, tries, roll(tries), strict=True):
            tried[i] += 1
            if not take(i, command, point, scale):
                last[i] = point
    return settled, outcomes, spent


# --------------------------------------------------------------------------- scoring
@dataclass(frozen=True)
class Scorer:
    """What scoring a front needs of its environment: reference point, weights, known front."""

    ref_point: np.ndarray
    num_weights: int = 50
    known_front: np.ndarray | None = None

    @classmethod
    def for_env(cls, env_id: str, ref_point: Sequence[float] | None = None, num_weights: int = 50) -> Scorer:
        """The documented reference point and known front of `env_id` (`ref_point` overrides)."""
        import agent.envs as envs

        ref = ref_point if ref_point is not None else envs.REF_POINTS.get(env_id)
        if ref is None:
            raise ValueError(f"no documented reference point for {env_id}; pass ref_point")
        return cls(np.asarray(ref, dtype=np.float64), num_weights, envs.known_front(env_id))

    def score(self, points: Sequence[FrontPoint], value_range: np.ndarray | None = None) -> dict[str, float]:
        """The indicators of the points' achieved returns, and their fidelity to the commands."""
        dim = self.ref_point.size
        achieved = np.array([p.achieved_return for p in points], dtype=np.float64).reshape(-1, dim)
        desired = np.array([p.desired_return for p in points], dtype=np.float64).reshape(-1, dim)
        return self.score_returns(achieved, desired, value_range)

    def score_returns(
        self, achieved: np.ndarray, desired: np.ndarray | None = None, value_range: np.ndarray | None = None
    ) -> dict[str, float]:
        """The indicators of a set of achieved returns; fidelity too where the commands are given
        (policies conditioned on weights, like CAPQL's, are asked no command)."""
        achieved = np.asarray(achieved, dtype=np.float64).reshape(-1, self.ref_point.size)
        metrics = indicators(achieved, self.ref_point, self.num_weights, self.known_front)
        if desired is not None:
            metrics.update(fidelity(desired, achieved, value_range))
        return metrics


def point_dicts(points: Sequence[FrontPoint]) -> list[dict[str, Any]]:
    """The points as plain dictionaries (result files, the run store, the trainer's last front)."""
    return [p.model_dump() for p in points]
