"""The dominating score, crowding distance and buffer sampling, against hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.buffer import (
    DUPLICATE_PENALTY,
    EpisodeBuffer,
    crowding_distance,
    dominating_score,
    non_dominated_mask,
    returns_to_go,
)

# A(0,4) B(4,0) C(2,2) are non-dominated, D(1,1) is dominated, E duplicates C.
POINTS = np.array([[0, 4], [4, 0], [2, 2], [1, 1], [2, 2]], dtype=float)


def test_crowding_distance_hand_computed() -> None:
    # Both objectives span 4. Objective 0 sorted: A0 D1 C2 E2 B4 -> D (2-0)/4, C (2-1)/4, E (4-2)/4.
    # Objective 1 sorted: B0 D1 C2 E2 A4 -> the same gaps. Extremes are infinite.
    distance = crowding_distance(POINTS)
    assert math.isinf(distance[0]) and math.isinf(distance[1])
    np.testing.assert_allclose(distance[2:], [0.5, 1.0, 1.0])


def test_crowding_distance_uneven_spacing() -> None:
    points = np.array([[0, 0], [1, 0.5], [3, 3], [4, 4]])
    # objective 0: (3-0)/4, (4-1)/4; objective 1: (3-0)/4, (4-0.5)/4
    np.testing.assert_allclose(crowding_distance(points)[1:3], [0.75 + 0.75, 0.75 + 0.875])


def test_non_dominated_mask_keeps_duplicates() -> None:
    assert non_dominated_mask(POINTS).tolist() == [True, True, True, False, True]


def test_dominating_score_without_crowding() -> None:
    score = dominating_score(POINTS, crowding_threshold=0.2)
    expected = [0.0, 0.0, 0.0, -math.sqrt(2) - DUPLICATE_PENALTY, -DUPLICATE_PENALTY]
    np.testing.assert_allclose(score, expected, rtol=0, atol=1e-12)


def test_dominating_score_doubles_crowded_distances() -> None:
    # With threshold 1.0, C (0.5), D (1.0) and E (1.0) are crowded: their scores double.
    score = dominating_score(POINTS, crowding_threshold=1.0)
    expected = [0.0, 0.0, 0.0, -2 * (math.sqrt(2) + DUPLICATE_PENALTY), -2 * DUPLICATE_PENALTY]
    np.testing.assert_allclose(score, expected, rtol=0, atol=1e-12)


def test_returns_to_go_discounted_and_undiscounted() -> None:
    rewards = np.array([[1.0, 0.0], [1.0, 1.0], [1.0, 2.0]])
    np.testing.assert_allclose(returns_to_go(rewards, 1.0), [[3, 3], [2, 3], [1, 2]])
    np.testing.assert_allclose(returns_to_go(rewards, 0.5), [[1.75, 1.0], [1.5, 2.0], [1.0, 2.0]])


def _buffer_with(returns: list[list[float]], max_size: int) -> EpisodeBuffer:
    buffer = EpisodeBuffer(max_size=max_size)
    for step, episode_return in enumerate(returns):
        # one-step episodes: the reward is the return
        buffer.add(np.zeros((1, 2)), np.zeros((1, 1)), np.array([episode_return]), step=step)
    return buffer


def test_prune_keeps_highest_scores() -> None:
    buffer = _buffer_with(POINTS.tolist(), max_size=3)
    buffer.prune()
    kept = sorted(map(tuple, buffer.returns().tolist()))
    assert kept == [(0.0, 4.0), (2.0, 2.0), (4.0, 0.0)]


def test_non_dominated_returns_one_episode_per_return() -> None:
    buffer = _buffer_with(POINTS.tolist(), max_size=10)
    returns = sorted(tuple(e.episode_return.tolist()) for e in buffer.non_dominated())
    assert returns == [(0.0, 4.0), (2.0, 2.0), (4.0, 0.0)]


def test_sample_pairs_timesteps_with_their_returns_to_go() -> None:
    buffer = EpisodeBuffer(max_size=10)
    for length in (3, 5):
        observations = np.arange(length, dtype=float)[:, None] * np.ones((1, 2))
        rewards = np.ones((length, 2))
        buffer.add(observations, np.arange(length, dtype=float)[:, None], rewards, step=0)
    batch = buffer.sample(500, np.random.default_rng(0))
    t = batch.observations[:, 0]
    # each sample's horizon is the steps left, and the return-to-go one per remaining step
    np.testing.assert_allclose(batch.desired_returns[:, 0], batch.desired_horizons)
    np.testing.assert_allclose(batch.actions[:, 0], t)
    lengths = t + batch.desired_horizons
    assert set(lengths.tolist()) == {3.0, 5.0}
    # episodes are drawn uniformly, not by length: about half the samples from each
    assert 0.4 < np.mean(lengths == 3.0) < 0.6
    # by step: each of the 8 stored steps alike, so 3/8 of the samples from the short episode,
    # every (episode, t) pair present and still matched with its own return-to-go
    by_step = buffer.sample(4000, np.random.default_rng(1), by_step=True)
    t, horizons = by_step.observations[:, 0], by_step.desired_horizons
    np.testing.assert_allclose(by_step.desired_returns[:, 0], horizons)
    assert set(zip((t + horizons).tolist(), t.tolist(), strict=True)) == {(3.0, i) for i in range(3)} | {
        (5.0, i) for i in range(5)
    }
    assert 0.34 < np.mean(t + horizons == 3.0) < 0.41


def test_prune_drops_duplicates_before_their_representative() -> None:
    buffer = _buffer_with([[1.0, 1.0]] * 3, max_size=1)
    buffer.prune()
    # the first copy is the representative; the later copies carry the duplicate penalty
    assert [e.step for e in buffer.episodes] == [0]


@pytest.mark.parametrize("n", [1, 2])
def test_crowding_distance_tiny_sets_are_boundaries(n: int) -> None:
    assert np.all(np.isinf(crowding_distance(np.ones((n, 2)))))


@pytest.mark.parametrize("by_step", [False, True])
def test_front_fraction_draws_that_share_from_the_non_dominated_episodes(by_step: bool) -> None:
    # episodes of lengths 2 and 4 on the front ((1, 4) and (4, 1)) and 30 dominated one-step ones;
    # every observation is its episode's index, so a sample says where it came from
    buffer = EpisodeBuffer(max_size=100)
    front = {0: ([1.0, 4.0], 2), 1: ([4.0, 1.0], 4)}
    for index in range(32):
        episode_return, length = front.get(index, ([1.0, 1.0], 1))
        rewards = np.zeros((length, 2))
        rewards[-1] = episode_return
        buffer.add(np.full((length, 2), float(index)), np.zeros((length, 1)), rewards, step=index)
    plain = buffer.sample(4000, np.random.default_rng(0), by_step=by_step)
    mixed = buffer.sample(4000, np.random.default_rng(0), by_step=by_step, front_fraction=0.25)
    from_front = lambda batch: np.isin(batch.observations[:, 0], [0.0, 1.0])  # noqa: E731
    # without it the front is 2 of 32 episodes (6/36 of the steps); with it a quarter plus that share
    # of the rest; the first 1,000 samples are the front's own
    share = 6 / 36 if by_step else 2 / 32
    assert abs(from_front(plain).mean() - share) < 0.02
    assert from_front(mixed)[:1000].all()
    assert abs(from_front(mixed).mean() - (0.25 + 0.75 * share)) < 0.02
    # within the front: by episode the two alike, by step the 4-step episode twice the 2-step one
    front_part = mixed.observations[:1000, 0]
    expected = 2 / 3 if by_step else 1 / 2
    assert abs(np.mean(front_part == 1.0) - expected) < 0.05
    # timesteps stay paired with their own returns-to-go and horizons
    lengths = np.where(front_part == 1.0, 4.0, 2.0)
    horizons = mixed.desired_horizons[:1000]
    assert np.all((horizons >= 1) & (horizons <= lengths))
    assert set(horizons[front_part == 1.0].tolist()) == {1.0, 2.0, 3.0, 4.0}
    np.testing.assert_allclose(mixed.desired_returns[:1000].sum(axis=1), 5.0)


def test_front_cache_follows_the_buffer() -> None:
    buffer = _buffer_with([[1.0, 1.0], [0.0, 0.5]], max_size=10)
    first = buffer.sample(50, np.random.default_rng(0), front_fraction=1.0)
    np.testing.assert_allclose(first.desired_returns, [[1.0, 1.0]] * 50)
    buffer.add(np.ones((1, 2)), np.zeros((1, 1)), np.array([[2.0, 2.0]]), step=2)
    second = buffer.sample(50, np.random.default_rng(0), front_fraction=1.0)
    np.testing.assert_allclose(second.desired_returns, [[2.0, 2.0]] * 50)
