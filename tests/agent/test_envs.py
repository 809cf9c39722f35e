"""The thesis environments: CCDST's dynamics and front, and the deterministic variants."""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # before anything imports pygame

import json
import math
import pickle

import gymnasium
import mo_gymnasium
import moocore
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from mo_gymnasium.wrappers import LinearReward
from mo_gymnasium.wrappers.vector import MOSyncVectorEnv

import agent  # noqa: F401  (registers the environments)
from agent.envs import (
    CCDST_ID,
    ENV_IDS,
    LUNAR_LANDER_DETERMINISTIC_ID,
    LUNAR_LANDER_ID,
    MOUNTAIN_CAR_DETERMINISTIC_ID,
    MOUNTAIN_CAR_ID,
    REF_POINTS,
    known_front,
    register_envs,
)
from agent.envs.ccdst import SEABED, treasure_value
from agent.envs.front import (
    CCDST_FRONT_JSON,
    CCDST_REF_POINT,
    CCDST_TRUE_HYPERVOLUME,
    ccdst_actions_for_front,
    ccdst_front_record,
    ccdst_true_front,
)

# Vector rewards make Gymnasium's checker warn that a reward should be a float; the float64 bounds of
# mo-gymnasium's own reward spaces make Box warn about casting. Neither is ours to fix.
pytestmark = [
    pytest.mark.filterwarnings("ignore:.*reward returned by `step\\(\\)` must be a float.*"),
    pytest.mark.filterwarnings("ignore:.*precision lowered by casting to float32.*"),
    # CCDST's observation space is unbounded, as in the thesis (Table 1).
    pytest.mark.filterwarnings("ignore:.*Box observation space m(in|ax)imum value is.*"),
    pytest.mark.filterwarnings("ignore:builtin type (SwigPy|swigvarlink).*:DeprecationWarning"),
]

SQRT3 = math.sqrt(3.0)


def make_ccdst(**kwargs: object) -> gymnasium.Env:
    return gymnasium.make(CCDST_ID, **kwargs)


def play(env: gymnasium.Env, actions: list[float], seed: int = 0) -> tuple[list[np.ndarray], np.ndarray, bool]:
    """Observations (reset included), total reward and whether the last step terminated."""
    observation, _ = env.reset(seed=seed)
    observations = [observation]
    total = np.zeros(2)
    terminated = False
    for action in actions:
        observation, reward, terminated, truncated, _ = env.step(np.array([action], dtype=np.float32))
        assert not truncated
        observations.append(observation)
        total += reward
        if terminated:
            break
    return observations, total, terminated


# ---------------------------------------------------------------- CCDST dynamics


@pytest.mark.parametrize(
    ("action", "expected"),
    [
        (0.0, (SQRT3 / 2, 0.5)),  # theta = 2pi/3: (sin, -cos) = (0.866, 0.5), sixty degrees off vertical
        (0.5, (0.5, SQRT3 / 2)),  # theta = 5pi/6: thirty degrees off vertical
        (1.0, (0.0, 1.0)),  # theta = pi: straight down
    ],
)
def test_one_step_moves_one_unit_along_the_heading(action: float, expected: tuple[float, float]) -> None:
    observations, _, _ = play(make_ccdst(), [action])
    np.testing.assert_array_equal(observations[0], [0.0, 0.0])
    np.testing.assert_allclose(observations[1], expected, atol=1e-6)
    assert observations[1].dtype == np.float32 and observations[1].shape == (2,)


def test_straight_down_collects_the_first_treasure_in_one_step() -> None:
    # (0, 1) is the first seabed vertex, at d = 1: sqrt(25 - (1 - 6)^2) + 1 = 0 + 1 = 1.
    observations, total, terminated = play(make_ccdst(), [1.0, 1.0])
    assert terminated and len(observations) == 2
    np.testing.assert_allclose(total, [-1.0, 1.0], atol=1e-6)


def test_thirty_degree_ray_collects_at_its_seabed_crossing() -> None:
    # The ray y = sqrt(3) x meets the segment (1.03, 2.82)-(2.00, 3.46), slope m = 0.64/0.97, at
    # x = (2.82 - 1.03 m) / (sqrt(3) - m) = 1.996175, so d = 2x = 3.992350, inside the 4th step:
    # treasure = sqrt(25 - (3.992350 - 6)^2) + 1 = 5.579229.
    observations, total, terminated = play(make_ccdst(), [0.5] * 6)
    assert terminated and len(observations) == 5
    np.testing.assert_allclose(observations[-1], [1.996175, 3.457476], atol=1e-6)
    np.testing.assert_allclose(total, [-4.0, 5.579229], atol=1e-5)


def test_bent_path_collects_where_it_first_touches_the_seabed() -> None:
    # One step at sixty degrees to (sqrt(3)/2, 1/2), then straight down. At x = 0.866025 the seabed
    # (segment (0.35, 1.97)-(1.03, 2.82), slope 1.25) is at y = 1.97 + 1.25 (0.866025 - 0.35) =
    # 2.615032, reached during the 4th step; d = hypot(0.866025, 2.615032) = 2.754703 and
    # treasure = sqrt(25 - (2.754703 - 6)^2) + 1 = 4.803689.
    observations, total, terminated = play(make_ccdst(), [0.0, 1.0, 1.0, 1.0, 1.0])
    assert terminated and len(observations) == 5
    np.testing.assert_allclose(observations[-1], [SQRT3 / 2, 2.615032], atol=1e-6)
    np.testing.assert_allclose(total, [-4.0, 4.803689], atol=1e-5)


def test_sixty_degrees_every_step_misses_and_terminates_at_step_six() -> None:
    # After five steps (4.33, 2.5); the sixth passes x = 4.6 at depth 2.66 < 3.86, leaving the
    # seabed's x range without touching it.
    observations, total, terminated = play(make_ccdst(), [0.0] * 6)
    assert terminated and len(observations) == 7
    np.testing.assert_allclose(total, [-6.0, 0.0])
    np.testing.assert_allclose(observations[-1], [6 * SQRT3 / 2, 3.0], atol=1e-5)


def test_no_termination_before_the_sixth_step_of_a_miss() -> None:
    env = make_ccdst()
    env.reset(seed=0)
    flags = [env.step(np.array([0.0], dtype=np.float32))[2:4] for _ in range(6)]
    assert flags == [(False, False)] * 5 + [(True, False)]


@pytest.mark.parametrize(("out_of_range", "clipped"), [(1.7, 1.0), (-3.0, 0.0)])
def test_actions_are_clipped_to_the_unit_interval(out_of_range: float, clipped: float) -> None:
    actions = [0.0, 0.0, 0.0]
    observed, total, _ = play(make_ccdst(), [*actions, out_of_range, out_of_range])
    expected, expected_total, _ = play(make_ccdst(), [*actions, clipped, clipped])
    np.testing.assert_array_equal(np.array(observed), np.array(expected))
    np.testing.assert_array_equal(total, expected_total)


def test_observations_are_fresh_arrays_that_later_steps_never_change() -> None:
    env = make_ccdst()
    observations, _, _ = play(env, [0.0] * 4)  # stops short of the end of the episode
    snapshot = [observation.copy() for observation in observations]
    observations[-1][:] = 99.0  # a caller writing into its observation must not move the submarine
    observation, _, _, _, _ = env.step(np.array([0.0], dtype=np.float32))
    np.testing.assert_allclose(observation, [5 * SQRT3 / 2, 2.5], atol=1e-5)
    for kept, expected in zip(observations[:-1], snapshot[:-1], strict=True):
        np.testing.assert_array_equal(kept, expected)
    assert len({tuple(kept) for kept in snapshot}) == len(snapshot)
    assert len({id(kept) for kept in [*observations, observation]}) == len(observations) + 1


def test_stepping_a_finished_episode_is_an_error() -> None:
    env = make_ccdst().unwrapped
    env.reset(seed=0)
    env.step(np.array([1.0], dtype=np.float32))
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.array([1.0], dtype=np.float32))


def test_reset_accepts_options_and_restarts_at_the_origin() -> None:
    env = make_ccdst()
    play(env, [0.3, 0.3])
    observation, info = env.reset(seed=5, options={"anything": 1})
    np.testing.assert_array_equal(observation, [0.0, 0.0])
    assert info == {}


def test_treasure_at_the_seabed_vertices() -> None:
    # sqrt(25 - (d - 6)^2) + 1 at d = 1..6 is 1, 4, 5, 1 + sqrt(21), 1 + sqrt(24), 6.
    expected = [1.0, 4.0, 5.0, 1 + math.sqrt(21), 1 + math.sqrt(24), 6.0]
    np.testing.assert_allclose([treasure_value(d) for d in range(1, 7)], expected)
    distances = np.hypot(SEABED[:, 0], SEABED[:, 1])
    np.testing.assert_allclose(distances, [1, 2, 3, 4, 5, 6], atol=6e-3)
    assert treasure_value(1.0 - 1e-12) == 1.0  # rounding below the closest seabed point is no NaN


# ---------------------------------------------------------------- CCDST front


def test_true_front_values_and_hypervolume() -> None:
    front = ccdst_true_front()
    expected = [(-1, 1), (-2, 4), (-3, 5), (-4, 1 + math.sqrt(21)), (-5, 1 + math.sqrt(24)), (-6, 6)]
    np.testing.assert_allclose(front, expected, atol=1e-12)
    hypervolume = moocore.hypervolume(front, ref=CCDST_REF_POINT, maximise=True)
    assert hypervolume == pytest.approx(CCDST_TRUE_HYPERVOLUME, abs=1e-9)
    assert hypervolume == pytest.approx(27.481555, abs=1e-6)


def test_true_front_is_mutually_non_dominated() -> None:
    front = ccdst_true_front()
    for i, point in enumerate(front):
        for j, other in enumerate(front):
            if i != j:
                assert not (np.all(other >= point) and np.any(other > point)), (other, point)


def test_every_front_point_is_reached_in_the_env() -> None:
    front = ccdst_true_front()
    sequences = ccdst_actions_for_front()
    assert len(sequences) == len(front)
    env = make_ccdst()
    for point, actions in zip(front, sequences, strict=True):
        assert actions.dtype == np.float32 and actions.shape == (round(-point[0]), 1)
        _, total, terminated = play(env, list(actions[:, 0]))
        assert terminated
        np.testing.assert_allclose(total, point, atol=2e-6)


def test_no_episode_beats_the_true_front() -> None:
    front = ccdst_true_front()
    rng = np.random.default_rng(0)
    env = make_ccdst()
    policies = [[a] * 6 for a in np.linspace(0.0, 1.0, 101)]  # every straight line
    policies += [list(rng.uniform(0.0, 1.0, size=6)) for _ in range(300)]  # and random bends
    for actions in policies:
        _, total, _ = play(env, actions)
        # Some front point must weakly dominate every return an episode can achieve.
        assert np.any(np.all(front >= total - 1e-6, axis=1)), (actions, total)


def test_shipped_json_matches_the_computed_front() -> None:
    shipped = json.loads(CCDST_FRONT_JSON.read_text())
    computed = ccdst_front_record()
    assert shipped.keys() == computed.keys()
    for key in ("points", "treasure_positions", "reference_point", "hypervolume"):
        np.testing.assert_allclose(shipped[key], computed[key], atol=1e-12)


def test_known_fronts_and_reference_points() -> None:
    np.testing.assert_array_equal(known_front(CCDST_ID), ccdst_true_front())
    for env_id in (LUNAR_LANDER_DETERMINISTIC_ID, MOUNTAIN_CAR_DETERMINISTIC_ID, LUNAR_LANDER_ID):
        assert known_front(env_id) is None
    np.testing.assert_array_equal(REF_POINTS[CCDST_ID], [-7.0, 0.0])
    for env_id in (LUNAR_LANDER_ID, LUNAR_LANDER_DETERMINISTIC_ID):
        np.testing.assert_array_equal(REF_POINTS[env_id], [-101.0, -1001.0, -101.0, -101.0])
    for env_id in (MOUNTAIN_CAR_ID, MOUNTAIN_CAR_DETERMINISTIC_ID):
        np.testing.assert_array_equal(REF_POINTS[env_id], [-1000.0, -1000.0])
    with pytest.raises(ValueError):
        REF_POINTS[CCDST_ID][0] = 0.0  # shared state is read-only


# ---------------------------------------------------------------- registration and checks


def test_registration_is_idempotent_and_both_makes_work() -> None:
    register_envs()  # a second registration must neither raise nor re-register
    for env_id in ENV_IDS:
        for make in (gymnasium.make, mo_gymnasium.make):
            env = make(env_id)
            observation, _ = env.reset(seed=0)
            assert observation in env.observation_space
            env.close()
    assert gymnasium.spec(LUNAR_LANDER_DETERMINISTIC_ID).max_episode_steps == 1000
    assert gymnasium.spec(MOUNTAIN_CAR_DETERMINISTIC_ID).max_episode_steps == 999
    assert gymnasium.spec(CCDST_ID).max_episode_steps is None  # its horizon is in the MDP


@pytest.mark.parametrize(
    ("env_id", "reward_dim"),
    [(CCDST_ID, 2), (LUNAR_LANDER_DETERMINISTIC_ID, 4), (MOUNTAIN_CAR_DETERMINISTIC_ID, 2)],
)
def test_check_env_passes(env_id: str, reward_dim: int) -> None:
    env = gymnasium.make(env_id).unwrapped
    assert env.reward_space.shape == (reward_dim,)
    # The originals also declare "human", which would open a window: their rgb_array is tested below.
    check_env(env, skip_render_check=env_id != CCDST_ID)
    env.close()


@pytest.mark.parametrize(
    ("env_id", "shape"),
    [
        (CCDST_ID, (400, 400, 3)),
        (LUNAR_LANDER_DETERMINISTIC_ID, (400, 600, 3)),
        (MOUNTAIN_CAR_DETERMINISTIC_ID, (400, 600, 3)),
    ],
)
def test_rgb_array_render_changes_as_the_episode_runs(env_id: str, shape: tuple[int, int, int]) -> None:
    env = gymnasium.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    for _ in range(3):
        env.step(np.ones(env.action_space.shape, dtype=np.float32) * 0.2)
    later = env.render()
    env.close()
    for frame in (first, later):
        assert isinstance(frame, np.ndarray) and frame.shape == shape and frame.dtype == np.uint8
    assert np.any(first != later)


# ---------------------------------------------------------------- deterministic variants


def trajectory(env: gymnasium.Env, seed: int, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    observation, _ = env.reset(seed=seed)
    observations, rewards = [observation], []
    for action in actions:
        observation, reward, terminated, truncated, _ = env.step(action)
        observations.append(observation)
        rewards.append(reward)
        if terminated or truncated:
            break
    return np.array(observations), np.array(rewards)


@pytest.mark.parametrize(
    ("env_id", "original_id"),
    [(LUNAR_LANDER_DETERMINISTIC_ID, LUNAR_LANDER_ID), (MOUNTAIN_CAR_DETERMINISTIC_ID, MOUNTAIN_CAR_ID)],
)
def test_deterministic_variant_ignores_the_seed(env_id: str, original_id: str) -> None:
    env = gymnasium.make(env_id)
    actions = np.random.default_rng(3).uniform(-1, 1, size=(50, *env.action_space.shape)).astype(np.float32)
    reference_observations, reference_rewards = trajectory(env, 0, actions)
    assert len(reference_rewards) == 50
    for seed in (1, 2, 12345):
        observations, rewards = trajectory(env, seed, actions)
        np.testing.assert_array_equal(observations, reference_observations)
        np.testing.assert_array_equal(rewards, reference_rewards)
        assert env.unwrapped.np_random_seed == seed  # the seeding contract itself still holds
    # The same test on the stochastic original fails, so the check above is not vacuous.
    original = mo_gymnasium.make(original_id)
    assert not np.array_equal(original.reset(seed=1)[0], original.reset(seed=2)[0])


def test_deterministic_mountain_car_starts_at_rest_at_the_valley_bottom() -> None:
    env = gymnasium.make(MOUNTAIN_CAR_DETERMINISTIC_ID)
    for seed in (0, 7):
        observation, _ = env.reset(seed=seed)
        np.testing.assert_array_equal(observation, np.array([-math.pi / 6, 0.0], dtype=np.float32))
    first, _, _, _, _ = env.step(np.array([1.0], dtype=np.float32))
    kept = first.copy()
    first[:] = 0.0  # must not reach into the car's state
    second, _, _, _, _ = env.step(np.array([1.0], dtype=np.float32))
    assert second[0] > kept[0] > -math.pi / 6  # full throttle right keeps it moving right


def test_deterministic_lander_trajectory_does_not_depend_on_rendering() -> None:
    # With a render mode the lander also spawns exhaust particles in the physics world.
    actions = np.tile(np.array([[0.8, 0.7]], dtype=np.float32), (40, 1))
    plain, _ = trajectory(gymnasium.make(LUNAR_LANDER_DETERMINISTIC_ID), 0, actions)
    rendered, _ = trajectory(gymnasium.make(LUNAR_LANDER_DETERMINISTIC_ID, render_mode="rgb_array"), 9, actions)
    np.testing.assert_array_equal(plain, rendered)


def test_deterministic_lander_pickles_with_its_physics_seed() -> None:
    env = gymnasium.make(LUNAR_LANDER_DETERMINISTIC_ID, physics_seed=4).unwrapped
    copy = pickle.loads(pickle.dumps(env))
    assert copy.physics_seed == 4
    np.testing.assert_array_equal(copy.reset(seed=0)[0], env.reset(seed=1)[0])
    other_terrain = gymnasium.make(LUNAR_LANDER_DETERMINISTIC_ID).unwrapped.reset(seed=0)[0]
    assert not np.array_equal(other_terrain, env.reset(seed=0)[0])


# ---------------------------------------------------------------- mo-gymnasium wrappers


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_linear_reward_is_the_weighted_sum(env_id: str) -> None:
    env = mo_gymnasium.make(env_id)
    weights = np.linspace(0.2, 0.8, env.unwrapped.reward_space.shape[0])
    scalarised = LinearReward(env, weight=weights)
    scalarised.reset(seed=0)
    for _ in range(3):
        _, reward, terminated, _, info = scalarised.step(np.full(env.action_space.shape, 0.0, dtype=np.float32))
        assert np.ndim(reward) == 0
        assert reward == pytest.approx(float(np.dot(info["vector_reward"], weights)))
        if terminated:
            break


def test_linear_reward_on_ccdst_by_hand() -> None:
    # Straight down: reward (-1, 1); with weights (0.3, 0.7) that is -0.3 + 0.7 = 0.4.
    env = LinearReward(mo_gymnasium.make(CCDST_ID), weight=np.array([0.3, 0.7]))
    env.reset(seed=0)
    _, reward, terminated, _, _ = env.step(np.array([1.0], dtype=np.float32))
    assert terminated
    assert reward == pytest.approx(0.4, abs=1e-6)


def test_mo_vector_env_stacks_vector_rewards() -> None:
    # Straight down from the origin ends every episode at once with reward (-1, 1).
    envs = MOSyncVectorEnv([lambda: mo_gymnasium.make(CCDST_ID) for _ in range(3)])
    envs.reset(seed=[0, 1, 2])
    _, rewards, terminated, _, _ = envs.step(np.ones((3, 1), dtype=np.float32))
    envs.close()
    np.testing.assert_allclose(rewards, [[-1.0, 1.0]] * 3, atol=1e-6)
    assert terminated.tolist() == [True, True, True]
