"""Choosing the commands (desired return, desired horizon) of the next episodes.

As in PCN: take the best episodes by dominating score, keep their non-dominated returns, pick one at
random, raise one random objective by up to one standard deviation of those returns, and shorten the
horizon. The raised return is clipped to `max_return` so no command asks for the impossible.
"""

from __future__ import annotations

import numpy as np

from agent.buffer import EpisodeBuffer, non_dominated_mask


def choose_commands(
    buffer: EpisodeBuffer,
    count: int,
    num_top: int,
    rng: np.random.Generator,
    max_return: np.ndarray,
    horizon_decrement: float,
) -> tuple[np.ndarray, np.ndarray]:
    """`count` commands, one per episode to collect: returns (count, d) and horizons (count,)."""
    top = buffer.top(num_top)
    returns = np.stack([e.episode_return for e in top]).astype(np.float64)
    horizons = np.array([e.length for e in top], dtype=np.float64)
    keep = non_dominated_mask(returns)
    return perturbed_commands(returns[keep], horizons[keep], count, rng, max_return, horizon_decrement)


def perturbed_commands(
    returns: np.ndarray,
    horizons: np.ndarray,
    count: int,
    rng: np.random.Generator,
    max_return: np.ndarray,
    horizon_decrement: float,
) -> tuple[np.ndarray, np.ndarray]:
    """PCN's command rule on a set of returns: `count` times, one of them with one objective
    raised by up to one standard deviation of the set (capped at max_return), and its horizon
    shortened by `horizon_decrement` (at least 1)."""
    returns = np.asarray(returns, dtype=np.float64)
    horizons = np.asarray(horizons, dtype=np.float64)
    spread = returns.std(axis=0)

    chosen = rng.integers(0, returns.shape[0], size=count)
    desired_return = returns[chosen].copy()
    objective = rng.integers(0, returns.shape[1], size=count)
    rows = np.arange(count)
    desired_return[rows, objective] += rng.uniform(0.0, 1.0, size=count) * spread[objective]
    desired_return = np.minimum(desired_return, max_return)
    desired_horizon = np.maximum(horizons[chosen] - horizon_decrement, 1.0)
    return desired_return.astype(np.float32), desired_horizon.astype(np.float32)


def advance_command(
    desired_return: np.ndarray, desired_horizon: np.ndarray, reward: np.ndarray, max_return: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The command after one step: return minus the reward (clipped to max_return), horizon minus one.

    The horizon stays at least 1, so an episode that outlives its command keeps a valid input.
    """
    next_return = np.minimum(desired_return - reward, max_return).astype(np.float32)
    next_horizon = np.maximum(desired_horizon - 1.0, 1.0).astype(np.float32)
    return next_return, next_horizon


def sample_evaluation_commands(
    commands: list[tuple[np.ndarray, float]],
    count: int,
    rng: np.random.Generator,
    max_return: np.ndarray,
    horizon_decrement: float,
) -> list[tuple[np.ndarray, float]]:
    """`count` extra evaluation commands around `commands` by PCN's command rule (empty if either
    is empty). `pcn compare` draws them alike for both PCNs."""
    if count <= 0 or not commands:
        return []
    returns = np.stack([np.asarray(r, dtype=np.float64) for r, _ in commands])
    horizons = np.array([h for _, h in commands], dtype=np.float64)
    desired, horizon = perturbed_commands(returns, horizons, count, rng, max_return, horizon_decrement)
    return [(r, float(h)) for r, h in zip(desired, horizon, strict=True)]
