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


@pytest.mark.parametrize("strategy", ["mix", "feedback", "uniform", "gaussian", "epsilon", "pink"])
def test_noise_shape_clipping_and_per_dimension(strategy: str) -> None:
    exploration = make(strategy)
    for i in range(3):
        exploration.start_episode(i)
    greedy = np.tile([[0.9, 3.9]], (3, 1)).astype(np.float32)
    states = np.random.default_rng(1).normal(size=(100, 3, 5)).astype(np.float32)  # only feedback reads them
    samples = np.stack(
        [exploration.perturb(greedy, 1.0, np.arange(3), np.full(3, t), observations=states[t]) for t in range(100)]
    )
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
    with pytest.raises(ValueError, match="mix and feedback strategies only"):
        PCNConfig(noise_hold=4, noise_strategy="gaussian").validate()
    PCNConfig(noise_hold=4, noise_strategy="mix").validate()


def test_feedback_is_a_random_state_feedback_policy_per_episode() -> None:
    exploration = Exploration(
        "feedback", LOW, HIGH, np.random.default_rng(0), num_envs=2, episode_length=200, feedback_gain=1.5
    )
    envs = np.arange(2)
    for i in range(2):
        exploration.start_episode(i)
    greedy = np.zeros((2, 2), np.float32)
    states = np.array([[0.3, -0.2, 1.0], [0.3, -0.2, 1.0]], np.float32)
    first = exploration.perturb(greedy, 1.0, envs, np.zeros(2, int), observations=states)
    # ratio 1: center + half_range * tanh(K [s; 1]), K drawn once per episode with N(0, gain^2 / (d + 1))
    gains = [exploration.feedback_policy(i) for i in range(2)]
    assert all(k is not None and k.shape == (2, 4) for k in gains)
    center, half = (HIGH + LOW) / 2, (HIGH - LOW) / 2
    features = np.array([0.3, -0.2, 1.0, 1.0], np.float32)
    for i in range(2):
        np.testing.assert_allclose(first[i], center + half * np.tanh(gains[i] @ features), rtol=1e-5)
    assert np.all(first[0] != first[1])  # each environment has its own policy
    # a function of the state, not of time: the same state 50 steps later gets the same action,
    # another state another one
    later = exploration.perturb(greedy, 1.0, envs, np.full(2, 50), observations=states)
    np.testing.assert_array_equal(later, first)
    moved = exploration.perturb(greedy, 1.0, envs, np.full(2, 51), observations=states + 0.5)
    assert np.all(moved != first)
    # mixed with ratio r: (1 - r) a + r rho(s), clipped to the bounds
    actions = np.full((2, 2), 0.5, np.float32)
    mixed = exploration.perturb(actions, 0.25, envs, np.full(2, 52), observations=states)
    np.testing.assert_allclose(mixed, np.clip(0.75 * 0.5 + 0.25 * first, LOW, HIGH), rtol=1e-6)
    # a new episode draws a new policy
    exploration.start_episode(0)
    assert exploration.feedback_policy(0) is None
    fresh = exploration.perturb(greedy, 1.0, envs[:1], np.zeros(1, int), observations=states[:1])
    assert np.all(fresh[0] != first[0])
    with pytest.raises(ValueError, match="needs the observations"):
        exploration.perturb(greedy, 1.0, envs, np.zeros(2, int))


def test_feedback_gain_scales_the_draw_and_is_validated() -> None:
    from agent.config import PCNConfig

    rng_small, rng_large = np.random.default_rng(3), np.random.default_rng(3)
    small = Exploration("feedback", LOW, HIGH, rng_small, 1, 200, feedback_gain=0.5)
    large = Exploration("feedback", LOW, HIGH, rng_large, 1, 200, feedback_gain=2.0)
    state = np.ones((1, 3), np.float32)
    small.perturb(np.zeros((1, 2), np.float32), 1.0, np.zeros(1, int), np.zeros(1, int), observations=state)
    large.perturb(np.zeros((1, 2), np.float32), 1.0, np.zeros(1, int), np.zeros(1, int), observations=state)
    np.testing.assert_allclose(
        large.feedback_policy(0), 4.0 * small.feedback_policy(0), rtol=1e-6
    )  # same draw, 4x the gain
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="feedback_gain must be a positive number"):
            PCNConfig(noise_strategy="feedback", feedback_gain=bad).validate()


def test_mix_feedback_share_chooses_per_episode_between_the_uniform_draw_and_a_feedback_policy() -> None:
    from agent.config import PCNConfig

    greedy = np.full((2, 2), 0.5, np.float32)
    envs = np.arange(2)
    states = np.array([[0.1, 0.2, 0.3], [-0.4, 0.5, 0.6]], np.float32)
    # share 1: every episode mixes with its feedback policy, as the feedback strategy does
    mixed = Exploration("mix", LOW, HIGH, np.random.default_rng(5), 2, 200, hold=16, feedback_share=1.0)
    for i in range(2):
        mixed.start_episode(i)
    first = mixed.perturb(greedy, 0.4, envs, np.zeros(2, int), observations=states)
    rho = mixed.feedback_actions(envs, states)  # the gains are drawn: this reads them back
    np.testing.assert_allclose(first, np.clip(0.6 * 0.5 + 0.4 * rho, LOW, HIGH), rtol=1e-6)
    np.testing.assert_array_equal(mixed.perturb(greedy, 0.4, envs, np.full(2, 30), observations=states), first)
    # share 0 draws nothing more: the mix of before, draw for draw
    plain = Exploration("mix", LOW, HIGH, np.random.default_rng(5), 2, 200, hold=16)
    zero = Exploration("mix", LOW, HIGH, np.random.default_rng(5), 2, 200, hold=16, feedback_share=0.0)
    for t in range(40):
        if t % 20 == 0:
            for e in (plain, zero):
                e.start_episode(0)
                e.start_episode(1)
        np.testing.assert_array_equal(
            plain.perturb(greedy, 0.7, envs, np.full(2, t % 20)),
            zero.perturb(greedy, 0.7, envs, np.full(2, t % 20), observations=states),
        )
    # a share in between: about that share of episodes
    half = Exploration("mix", LOW, HIGH, np.random.default_rng(0), 1, 200, feedback_share=0.3)
    chosen = []
    for _ in range(2000):
        half.start_episode(0)
        chosen.append(bool(half._mix_feedback[0]))
    assert 0.27 < np.mean(chosen) < 0.33
    with pytest.raises(ValueError, match=r"feedback_share must be in \[0, 1\]"):
        PCNConfig(noise_strategy="mix", feedback_share=1.5).validate()
    with pytest.raises(ValueError, match="mix strategy only"):
        PCNConfig(noise_strategy="gaussian", feedback_share=0.5).validate()


def test_feedback_with_hold_draws_a_new_policy_every_hold_steps() -> None:
    exploration = Exploration("feedback", LOW, HIGH, np.random.default_rng(2), 1, 200, hold=4, feedback_gain=1.0)
    exploration.start_episode(0)
    state = np.array([[0.2, -0.1, 0.7]], np.float32)
    greedy, env = np.zeros((1, 2), np.float32), np.zeros(1, int)
    draws = [exploration.perturb(greedy, 1.0, env, np.full(1, t), observations=state) for t in range(9)]
    for t in (1, 2, 3):
        np.testing.assert_array_equal(draws[t], draws[0])  # one policy for steps 0-3, the same state
    np.testing.assert_array_equal(draws[7], draws[4])
    assert np.all(draws[4] != draws[0]) and np.all(draws[8] != draws[4])  # new policies at 4 and 8


@pytest.mark.parametrize("strategy", ["mix", "feedback", "uniform", "gaussian", "epsilon", "pink"])
def test_a_ratio_per_row_is_each_rows_scalar_ratio_draw_for_draw(strategy: str) -> None:
    """`noise_ladder` hands perturb one ratio per row: row i then gets exactly what a scalar ratio
    r_i would have given it from the same draws (the draws do not depend on the ratio)."""
    greedy = np.tile([[0.2, 1.5]], (3, 1)).astype(np.float32)
    ratios = np.array([0.9, 0.3, 0.0], dtype=np.float32)
    states = np.random.default_rng(1).normal(size=(3, 5)).astype(np.float32)
    per_row = make(strategy, seed=4)
    for i in range(3):
        per_row.start_episode(i)
    mixed = per_row.perturb(greedy, ratios, np.arange(3), np.zeros(3, int), observations=states)
    for i, r in enumerate(ratios.tolist()):
        scalar = make(strategy, seed=4)
        for j in range(3):
            scalar.start_episode(j)
        alone = scalar.perturb(greedy, float(r), np.arange(3), np.zeros(3, int), observations=states)
        if r > 0:  # a scalar 0 returns before drawing; the per-row call drew for the others
            np.testing.assert_allclose(mixed[i], alone[i], atol=1e-6)
    np.testing.assert_array_equal(mixed[2], greedy[2])  # ratio 0: the greedy action itself
    assert not np.allclose(mixed[0], greedy[0])
