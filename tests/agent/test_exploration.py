"""Noise strategies: shape, per-dimension draws, clipping, decay schedule, temporal correlation."""

from __future__ import annotations

import numpy as np
import pytest

from agent.exploration import Exploration, coloured_noise, noise_ratio

LOW = np.array([-1.0, 0.0], dtype=np.float32)
HIGH = np.array([1.0, 4.0], dtype=np.float32)


def make(strategy: str, seed: int = 0) -> Exploration:
    return Exploration(strategy, LOW, HIGH, np.random.default_rng(seed), num_envs=3, episode_length=200)


def test_decay_schedule_values() -> None:
    assert noise_ratio(0, 0.5, 100, 0.1) == pytest.approx(0.5)
    assert noise_ratio(50, 0.5, 100, 0.1) == pytest.approx(0.25)
    assert noise_ratio(80, 0.5, 100, 0.1) == pytest.approx(0.1)  # 0.1 is both the decay and the floor
    assert noise_ratio(90, 0.5, 100, 0.1) == pytest.approx(0.1)  # floor, not 0.05
    assert noise_ratio(10_000, 0.5, 100, 0.1) == pytest.approx(0.1)
    assert noise_ratio(10_000, 0.3, 0, 0.0) == pytest.approx(0.3)  # cutoff 0: constant


@pytest.mark.parametrize("strategy", ["mix", "uniform", "gaussian", "epsilon", "pink"])
def test_noise_shape_clipping_and_per_dimension(strategy: str) -> None:
    exploration = make(strategy)
    for i in range(3):
        exploration.start_episode(i)
    greedy = np.tile([[0.9, 3.9]], (3, 1)).astype(np.float32)
    samples = np.stack([exploration.perturb(greedy, 1.0, np.arange(3), np.full(3, t)) for t in range(100)])
    assert samples.shape == (100, 3, 2) and samples.dtype == np.float32
    assert np.all(samples >= LOW) and np.all(samples <= HIGH)
    # noise moved the actions, and each dimension got its own draw
    assert not np.allclose(samples, greedy)
    assert np.std(samples[..., 0] - samples[..., 1]) > 0


def test_additive_noise_scales_with_half_range_and_ratio() -> None:
    exploration = make("gaussian")
    greedy = np.tile([[0.0, 2.0]], (20_000, 1)).astype(np.float32)
    noisy = exploration.perturb(greedy, 0.1, np.zeros(20_000, int), np.zeros(20_000, int))
    # half ranges are 1 and 2, so the standard deviations are 0.1 and 0.2 (no clipping this close)
    np.testing.assert_allclose(noisy.std(axis=0), [0.1, 0.2], rtol=0.03)


def test_convex_mix_interpolates_with_uniform_actions() -> None:
    greedy = np.tile([[0.5, 1.0]], (20_000, 1)).astype(np.float32)
    noisy = make("mix").perturb(greedy, 0.25, np.zeros(20_000, int), np.zeros(20_000, int))
    # E[(1 - r) a + r u] = 0.75 a + 0.25 * centre
    np.testing.assert_allclose(noisy.mean(axis=0), [0.75 * 0.5, 0.75 * 1.0 + 0.25 * 2.0], atol=0.01)


def test_epsilon_replaces_each_dimension_with_probability_ratio() -> None:
    greedy = np.tile([[0.123, 1.234]], (20_000, 1)).astype(np.float32)
    noisy = make("epsilon").perturb(greedy, 0.3, np.zeros(20_000, int), np.zeros(20_000, int))
    replaced = noisy != greedy
    np.testing.assert_allclose(replaced.mean(axis=0), [0.3, 0.3], atol=0.015)
    # independently per dimension: both replaced 0.3 * 0.3 of the time, not 0.3
    assert abs(np.mean(replaced[:, 0] & replaced[:, 1]) - 0.09) < 0.015


def test_zero_ratio_is_greedy_but_clipped() -> None:
    greedy = np.array([[2.0, -1.0]], dtype=np.float32)
    assert make("gaussian").perturb(greedy, 0.0, np.zeros(1, int), np.zeros(1, int)).tolist() == [[1.0, 0.0]]


def _lag_one_autocorrelation(x: np.ndarray) -> float:
    return float(np.corrcoef(x[:-1], x[1:])[0, 1])


def test_pink_noise_is_unit_variance_and_temporally_correlated() -> None:
    rng = np.random.default_rng(0)
    pink = coloured_noise(1.0, 1000, 2, rng)
    white = coloured_noise(0.0, 1000, 2, rng)
    assert pink.shape == (1000, 2)
    np.testing.assert_allclose(pink.std(axis=0), 1.0, rtol=1e-5)
    assert _lag_one_autocorrelation(pink[:, 0]) > 0.5
    assert abs(_lag_one_autocorrelation(white[:, 0])) < 0.1
    assert abs(np.corrcoef(pink[:, 0], pink[:, 1])[0, 1]) < 0.3  # dimensions independent


def test_same_seed_same_noise() -> None:
    greedy = np.zeros((3, 2), dtype=np.float32)
    a, b = make("pink", seed=7), make("pink", seed=7)
    for exploration in (a, b):
        for i in range(3):
            exploration.start_episode(i)
    idx, t = np.arange(3), np.zeros(3, int)
    np.testing.assert_array_equal(a.perturb(greedy, 0.5, idx, t), b.perturb(greedy, 0.5, idx, t))


def test_mix_holds_its_uniform_draw_for_hold_steps_per_environment() -> None:
    exploration = Exploration("mix", LOW, HIGH, np.random.default_rng(0), num_envs=2, episode_length=200, hold=3)
    greedy = np.zeros((2, 2), np.float32)
    envs = np.arange(2)
    for i in range(2):
        exploration.start_episode(i)
    # ratio 1: the action is the uniform draw itself
    draws = [exploration.perturb(greedy, 1.0, envs, np.full(2, t)) for t in range(7)]
    for t in (1, 2):
        np.testing.assert_array_equal(draws[t], draws[0])  # held for steps 0-2
    np.testing.assert_array_equal(draws[4], draws[3])
    np.testing.assert_array_equal(draws[5], draws[3])
    assert np.all(draws[3] != draws[0]) and np.all(draws[6] != draws[3])  # redrawn at 3 and 6
    assert np.all(draws[0][0] != draws[0][1])  # each environment has its own draw
    # with ratio r the held draw enters as (1 - r) a + r u
    mixed = exploration.perturb(np.full((2, 2), 0.5, np.float32), 0.25, envs, np.full(2, 7))
    np.testing.assert_allclose(mixed, 0.75 * 0.5 + 0.25 * draws[6], rtol=1e-6)
    # a new episode draws afresh at its first step
    exploration.start_episode(0)
    fresh = exploration.perturb(greedy, 1.0, envs[:1], np.zeros(1, int))
    assert np.all(fresh[0] != draws[6][0])


def test_hold_one_is_the_thesis_mix_draw_for_draw() -> None:
    greedy = np.tile([[0.5, 1.0]], (3, 1)).astype(np.float32)
    plain, held = make("mix", seed=4), Exploration("mix", LOW, HIGH, np.random.default_rng(4), 3, 200, hold=1)
    for t in range(5):
        np.testing.assert_array_equal(
            plain.perturb(greedy, 0.6, np.arange(3), np.full(3, t)),
            held.perturb(greedy, 0.6, np.arange(3), np.full(3, t)),
        )


def test_noise_hold_is_validated() -> None:
    from agent.config import PCNConfig

    with pytest.raises(ValueError, match="noise_hold must be >= 1"):
        PCNConfig(noise_hold=0, noise_strategy="mix").validate()
    with pytest.raises(ValueError, match="mix strategy only"):
        PCNConfig(noise_hold=4, noise_strategy="gaussian").validate()
    PCNConfig(noise_hold=4, noise_strategy="mix").validate()
