"""mo-gymnasium's own environments: known fronts, and the defaults an environment's reward space implies.

Known fronts. mo-gymnasium ships the true front of Deep Sea Treasure and an approximate front
(the convex coverage set its author computed) of Minecart as ``env.unwrapped.pareto_front(gamma)``;
PCN trains on undiscounted returns, so the fronts are taken with gamma = 1.

Defaults from the reward space. Where an environment declares finite per-step reward bounds
``[low, high]`` (``env.unwrapped.reward_space``) and a time limit ``T`` (its spec's
``max_episode_steps``), every episode of n = 1..T steps returns between ``n * low`` and ``n * high``
on each objective, so:

- the worst return is ``min(low, T * low)`` and the best ``max(high, T * high)``;
- ``ref_point`` (hypervolume) is one below the worst return, so even the worst policy spans a
  non-zero volume;
- ``max_return`` (the cap on desired returns) is the best return;
- ``scaling_factor`` makes every scaled desired return at most 1 in magnitude:
  ``1 / max(|worst|, |best|)`` per objective (1 where both are 0), and ``1 / T`` for the horizon.

These bounds are loose where rewards are sparse (Deep Sea Treasure's treasure is collected once,
not every step), which is why the benchmarks have presets. Where a bound is infinite (the MuJoCo
tasks, the lunar lander's shaping) or there is no time limit, the value cannot be derived and the
trainer asks for the flag (``--ref-point``, ``--max-return``, ``--scaling-factor``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

DEEP_SEA_TREASURE_ID = "deep-sea-treasure-v0"
MINECART_ID = "minecart-v0"
MINECART_DETERMINISTIC_ID = "minecart-deterministic-v0"

#: Ids whose front mo-gymnasium computes (``pareto_front``), as shipped by mo-gymnasium 1.3.
KNOWN_FRONT_IDS: tuple[str, ...] = (DEEP_SEA_TREASURE_ID, MINECART_ID, MINECART_DETERMINISTIC_ID)


@functools.cache
def _pareto_front(env_id: str) -> np.ndarray:
    import gymnasium
    import mo_gymnasium  # noqa: F401  (registers its environments)

    env = gymnasium.make(env_id, disable_env_checker=True)
    try:
        front = np.array(env.unwrapped.pareto_front(gamma=1.0), dtype=np.float64)  # type: ignore[attr-defined]
    finally:
        env.close()
    front.setflags(write=False)  # cached and shared: nobody may move a point
    return front


def mo_gym_known_front(env_id: str) -> np.ndarray | None:
    """mo-gymnasium's front of `env_id` (undiscounted), or None where it ships none we trust."""
    if env_id not in KNOWN_FRONT_IDS:
        return None
    return _pareto_front(env_id)


@dataclass(frozen=True)
class ReturnBounds:
    """Per-objective bounds of an episode's return implied by the reward space and time limit."""

    worst: np.ndarray
    best: np.ndarray
    horizon: int

    def ref_point(self) -> np.ndarray:
        return self.worst - 1.0

    def max_return(self) -> np.ndarray:
        return self.best.copy()

    def scaling_factor(self) -> np.ndarray:
        magnitude = np.maximum(np.abs(self.worst), np.abs(self.best))
        per_objective = np.where(magnitude > 0, 1.0 / np.where(magnitude > 0, magnitude, 1.0), 1.0)
        return np.append(per_objective, 1.0 / self.horizon)


def return_bounds(env: Any) -> ReturnBounds | None:
    """The bounds of `env`'s episode returns, or None where its reward space or time limit is unbounded."""
    space = getattr(env.unwrapped, "reward_space", None)
    horizon = getattr(getattr(env, "spec", None), "max_episode_steps", None)
    if space is None or not horizon:
        return None
    low = np.asarray(space.low, dtype=np.float64).ravel()
    high = np.asarray(space.high, dtype=np.float64).ravel()
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        return None
    worst = np.minimum(low, horizon * low)
    best = np.maximum(high, horizon * high)
    return ReturnBounds(worst, best, int(horizon))
