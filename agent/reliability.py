"""Reliability: one command played N times, and how often stated conditions hold.

A PCN policy is greedy, so on a deterministic task every run of a command is the same episode. On a
stochastic task (`mo-lunar-lander-continuous-v3`'s terrain and push, `mo-mountaincarcontinuous-v0`'s
start, MuJoCo's reset noise) the seed changes the start, and one command gives a cloud of returns.
`assess_command` rolls the command out once per seed, the seeds' episodes in lock-step through
`agent.evaluation.run_episodes` (`rollout_batch`: one policy call per step for every run still going; each episode is
exactly the one `agent.evaluation.run_episode`, and so `evaluate_command`, gives its seed, which
the tests check), checks each run against
the `Condition`s a person states ("landing > 0": lands; "time >= -150"), and counts how often each
held ("lands: 7 of 10").

Run k of a request uses seed `first_seed + k`, as `pcn eval` and the server's REST rollouts do, so
the same runs can be reproduced with `evaluate_command(..., seeds=run_seeds(first_seed, n))`.
"""

from __future__ import annotations

import logging
import operator
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Literal

import gymnasium as gym
import numpy as np

import agent.envs as envs
from agent.command import Command
from agent.evaluation import run_episodes
from agent.model import ActingPolicy
from agent.objectives import objective_names

logger = logging.getLogger(__name__)

MAX_RUNS = 100
"""Most runs of one command a reliability request may ask for."""
BATCH_SIZE = 25
"""Runs played in lock-step at a time (one environment each)."""

Comparison = Literal[">", ">=", "<", "<="]
Quantity = int | Literal["length"]

_COMPARE: dict[str, Callable[[float, float], bool]] = {
    ">": operator.gt,
    ">=": operator.ge,
    "<": operator.lt,
    "<=": operator.le,
}

#: Tasks whose episodes do not depend on the seed: every run of a command is the same episode.
DETERMINISTIC_ENV_IDS: frozenset[str] = frozenset(
    {
        envs.CCDST_ID,
        envs.LUNAR_LANDER_DETERMINISTIC_ID,
        envs.MOUNTAIN_CAR_DETERMINISTIC_ID,
        envs.MINECART_DETERMINISTIC_ID,
        "deep-sea-treasure-v0",
    }
)

_LANDER_IDS = ("mo-lunar-lander-continuous-v3", envs.LUNAR_LANDER_DETERMINISTIC_ID)


@dataclass(frozen=True)
class Condition:
    """A bound on one outcome of an episode: objective `quantity`'s achieved return, or (with
    `quantity="length"`) the number of steps it took, compared with `threshold`."""

    quantity: Quantity
    comparison: Comparison
    threshold: float
    label: str = ""
    """What a person calls it ("lands"); empty: described from the bound itself."""

    def __post_init__(self) -> None:
        if self.comparison not in _COMPARE:
            raise ValueError(f"comparison must be one of {sorted(_COMPARE)}, got {self.comparison!r}")
        if self.quantity != "length" and (isinstance(self.quantity, bool) or not isinstance(self.quantity, int)):
            raise ValueError(f"quantity must be an objective index or 'length', got {self.quantity!r}")
        if not np.isfinite(self.threshold):
            raise ValueError(f"threshold must be finite, got {self.threshold}")

    def check(self, reward_dim: int) -> None:
        """ValueError unless the condition names an objective the task has."""
        if self.quantity != "length" and not 0 <= int(self.quantity) < reward_dim:
            raise ValueError(
                f"condition on objective {self.quantity}, but the task has {reward_dim} (0-{reward_dim - 1})"
            )

    def value(self, achieved_return: Sequence[float], length: int) -> float:
        return float(length) if self.quantity == "length" else float(achieved_return[int(self.quantity)])

    def holds(self, achieved_return: Sequence[float], length: int) -> bool:
        return bool(_COMPARE[self.comparison](self.value(achieved_return, length), self.threshold))

    def describe(self, names: Sequence[str]) -> str:
        """'lands (landing > 0)', or 'time >= -150' without a label."""
        name = "steps" if self.quantity == "length" else names[int(self.quantity)]
        bound = f"{name} {self.comparison} {self.threshold:g}"
        return f"{self.label} ({bound})" if self.label else bound


def preset_conditions(env_id: str) -> list[Condition]:
    """Conditions a task's reward defines: the lander's first objective is +100 for a landing and
    -100 for a crash (mo-gymnasium's reward space), so landing > 0 is "lands"."""
    if env_id in _LANDER_IDS:
        return [Condition(0, ">", 0.0, "lands"), Condition(0, ">", -100.0, "does not crash")]
    return []


def run_seeds(first_seed: int | None, count: int) -> list[int | None]:
    """The seeds of `count` runs: first_seed, first_seed + 1, ... (all None: unseeded)."""
    return [None if first_seed is None else first_seed + k for k in range(count)]


@dataclass(frozen=True)
class Run:
    """One rollout of the command: its seed, what it achieved, and which conditions held."""

    seed: int | None
    achieved_return: list[float]
    length: int
    held: list[bool]


@dataclass
class Reliability:
    """N runs of one command and how often each condition held."""

    desired_return: list[float]
    desired_horizon: float
    conditions: list[Condition]
    runs: list[Run] = field(default_factory=list)
    deterministic_env: bool = False
    """The task is one of DETERMINISTIC_ENV_IDS: the seed cannot change the episode."""

    @property
    def held_counts(self) -> list[int]:
        """Per condition, how many runs it held in."""
        return [sum(run.held[i] for run in self.runs) for i in range(len(self.conditions))]

    @property
    def identical(self) -> bool:
        """Every run achieved exactly the same return in the same number of steps."""
        first = self.runs[0] if self.runs else None
        return all(run.achieved_return == first.achieved_return and run.length == first.length for run in self.runs)  # type: ignore[union-attr]

    def achieved(self) -> np.ndarray:
        """The runs' achieved returns, one row per run."""
        return np.array([run.achieved_return for run in self.runs], dtype=np.float64).reshape(len(self.runs), -1)


def iter_runs(
    policy: ActingPolicy,
    make_env: Callable[[], gym.Env],
    desired_return: np.ndarray,
    desired_horizon: float,
    seeds: Sequence[int | None],
    conditions: Sequence[Condition] = (),
    max_steps: int | None = None,
    batch_size: int = BATCH_SIZE,
) -> Iterator[Run]:
    """One `Run` per seed, in seed order, a batch of `batch_size` at a time played in lock-step on
    environments from `make_env` (closed at the end; stop early by closing the iterator)."""
    for condition in conditions:
        condition.check(policy.reward_dim)
    command = Command.validated(desired_return, desired_horizon, policy.reward_dim)
    envs: list[gym.Env] = []
    try:
        for start in range(0, len(seeds), batch_size):
            batch = list(seeds[start : start + batch_size])
            while len(envs) < len(batch):
                envs.append(make_env())
            jobs = [(command.desired_return, command.desired_horizon, seed) for seed in batch]
            episodes = run_episodes(policy, envs[: len(batch)], jobs, max_steps)
            for seed, (achieved, length) in zip(batch, episodes, strict=True):
                values = [float(x) for x in achieved]
                yield Run(seed, values, length, [c.holds(values, length) for c in conditions])
    finally:
        for env in envs:
            env.close()


def assess_command(
    policy: ActingPolicy,
    make_env: Callable[[], gym.Env],
    env_id: str,
    desired_return: np.ndarray,
    desired_horizon: float,
    first_seed: int | None,
    count: int,
    conditions: Sequence[Condition] = (),
    max_steps: int | None = None,
    max_runs: int = MAX_RUNS,
) -> Reliability:
    """Roll the command out `count` times (seeds first_seed, first_seed + 1, ...) and count, per
    condition, the runs it held in. ValueError when count is outside 1..max_runs."""
    if not 1 <= count <= max_runs:
        raise ValueError(f"runs must be between 1 and {max_runs}, got {count}")
    result = Reliability(
        desired_return=[float(x) for x in desired_return],
        desired_horizon=float(desired_horizon),
        conditions=list(conditions),
        deterministic_env=env_id in DETERMINISTIC_ENV_IDS,
    )
    seeds = run_seeds(first_seed, count)
    result.runs.extend(iter_runs(policy, make_env, desired_return, desired_horizon, seeds, conditions, max_steps))
    names = objective_names(env_id, policy.reward_dim)
    counts = zip(result.conditions, result.held_counts, strict=True)
    logger.debug("%d runs of %s: %s", count, result.desired_return, [f"{c.describe(names)} {n}" for c, n in counts])
    return result
