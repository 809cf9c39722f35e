"""Command selection stays within bounds and follows PCN's rule; commands count down."""

from __future__ import annotations

import numpy as np

from agent.buffer import EpisodeBuffer
from agent.commands import advance_command, choose_commands


def make_buffer() -> EpisodeBuffer:
    buffer = EpisodeBuffer(max_size=50)
    rng = np.random.default_rng(0)
    for step in range(30):
        length = int(rng.integers(2, 8))
        rewards = rng.uniform(-1, 1, size=(length, 2))
        buffer.add(np.zeros((length, 3)), np.zeros((length, 1)), rewards, step=step)
    return buffer


def test_commands_start_from_non_dominated_returns_raised_by_at_most_one_std() -> None:
    buffer = make_buffer()
    max_return = np.array([10.0, 10.0], dtype=np.float32)
    returns, horizons = choose_commands(buffer, 500, 10, np.random.default_rng(1), max_return, 2.0)
    top = buffer.top(10)
    top_returns = np.stack([e.episode_return for e in top])
    top_lengths = np.array([e.length for e in top])
    spread = top_returns.std(axis=0) + 1e-6
    assert returns.shape == (500, 2) and horizons.shape == (500,)
    for desired, horizon in zip(returns, horizons, strict=True):
        # some top episode's return, with one objective raised by at most one standard deviation
        diffs = desired - top_returns
        match = np.all(diffs >= -1e-6, axis=1) & (np.sum(diffs > 1e-6, axis=1) <= 1) & np.all(diffs <= spread, axis=1)
        assert match.any()
        assert horizon in np.maximum(top_lengths[match] - 2.0, 1.0)


def test_commands_are_clipped_to_max_return_and_horizon_at_least_one() -> None:
    buffer = make_buffer()
    max_return = np.array([-5.0, -5.0], dtype=np.float32)
    returns, horizons = choose_commands(buffer, 100, 10, np.random.default_rng(2), max_return, 100.0)
    assert np.all(returns <= max_return)
    assert np.all(horizons == 1.0)


def test_advance_command_counts_down_and_clips() -> None:
    desired, horizon = advance_command(np.array([3.0, 1.0]), np.float32(2), np.array([1.0, -4.0]), np.array([5.0, 4.0]))
    np.testing.assert_allclose(desired, [2.0, 4.0])  # 1 - (-4) = 5 is clipped to 4
    assert horizon == 1.0
    _, horizon = advance_command(desired, horizon, np.zeros(2), np.array([5.0, 4.0]))
    assert horizon == 1.0  # never below one
