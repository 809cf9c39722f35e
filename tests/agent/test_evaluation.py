"""The one evaluator: front points from real rollouts, and the fidelity indicator on hand-computed cases."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import agent.envs as envs
from agent.evaluation import (
    Scorer,
    command_shortfall,
    evaluate_commands,
    fidelity,
    nearby_horizons,
    objective_range,
    settle_commands,
    shortfalls,
    worst_shortfalls,
)
from agent.metrics import hypervolume, indicators
from agent.pcn import make_env


class ConstantPolicy:
    """Acts the same in every state: CCDST's action 1.0 heads straight down."""

    reward_dim = 2
    continuous = True
    max_return = np.array([0.0, 6.0], dtype=np.float32)

    def __init__(self, action: float) -> None:
        self.action = action

    def act(self, observation: np.ndarray, desired_return: np.ndarray, desired_horizon: np.ndarray) -> np.ndarray:
        return np.full((observation.shape[0], 1), self.action, dtype=np.float32)


def test_shortfall_is_the_gap_below_the_command_over_the_range() -> None:
    # 1 below on the first objective (range 7), 0.5 above on the second (costs nothing)
    shortfall = command_shortfall([-3.0, 5.0], [-4.0, 5.5], [7.0, 6.0])
    np.testing.assert_allclose(shortfall, [1 / 7, 0.0])
    with pytest.raises(ValueError, match="positive"):
        command_shortfall([0.0], [0.0], [0.0])


def test_fidelity_counts_commands_within_tolerance_on_every_objective() -> None:
    desired = np.array([[-1.0, 1.0], [-3.0, 5.0], [-5.0, 5.8]])
    # range: (4, 4.8). Shortfalls: first exact; second 0.1/4 = 0.025 and 0.3/4.8 = 0.0625;
    # third exceeds on time, 0.2/4.8 = 0.0417 on treasure
    achieved = np.array([[-1.0, 1.0], [-3.1, 4.7], [-4.0, 5.6]])
    np.testing.assert_allclose(objective_range(desired), [4.0, 4.8])
    result = fidelity(desired, achieved)
    assert result["fidelity"] == pytest.approx(2 / 3)
    assert result["mean_shortfall"] == pytest.approx((0.0 + 0.3 / 4.8 + 0.2 / 4.8) / 3)
    # a looser tolerance delivers all three
    assert fidelity(desired, achieved, tolerance=0.07)["fidelity"] == 1.0


def test_shortfalls_per_objective_and_worst() -> None:
    desired = np.array([[-1.0, 1.0], [-3.0, 5.0], [-5.0, 5.8]])
    achieved = np.array([[-1.0, 1.0], [-3.1, 4.7], [-4.0, 5.6]])
    # the case above per objective, on the range (4, 4.8)
    expected = [[0.0, 0.0], [0.1 / 4, 0.3 / 4.8], [0.0, 0.2 / 4.8]]
    np.testing.assert_allclose(shortfalls(desired, achieved), expected)
    np.testing.assert_allclose(worst_shortfalls(desired, achieved), [0.0, 0.3 / 4.8, 0.2 / 4.8])
    # on a given range instead of the commands' own
    np.testing.assert_allclose(shortfalls(desired, achieved, np.array([1.0, 1.0]))[1], [0.1, 0.3])
    assert shortfalls(np.zeros((0, 2)), np.zeros((0, 2))).shape == (0, 2)
    assert worst_shortfalls(np.zeros((0, 2)), np.zeros((0, 2))).shape == (0,)
    with pytest.raises(ValueError, match="differ in shape"):
        shortfalls(desired, achieved[:2])


def test_a_single_command_is_judged_on_its_own_magnitude() -> None:
    np.testing.assert_allclose(objective_range(np.array([[-3.0, 0.0]])), [3.0, 1.0])
    result = fidelity(np.array([[-3.0, 0.0]]), np.array([[-3.3, 0.0]]))
    assert result == {"fidelity": 0.0, "mean_shortfall": pytest.approx(0.1)}
    assert math.isnan(fidelity(np.zeros((0, 2)), np.zeros((0, 2)))["fidelity"])


def test_evaluate_commands_rolls_out_the_real_environment() -> None:
    env = make_env("ccdst-v0")
    down = ConstantPolicy(1.0)  # straight down: the treasure at depth 1, worth 1, in one step
    commands = [(np.array([-1.0, 1.0]), 1.0), (np.array([-3.0, 5.0]), 3.0)]
    points = evaluate_commands(down, env, commands, [0, 1])
    assert [p.desired_return for p in points] == [[-1.0, 1.0], [-3.0, 5.0]]
    for point in points:
        assert point.achieved_returns == [[-1.0, 1.0], [-1.0, 1.0]]  # one per seed
        assert point.achieved_return == [-1.0, 1.0] and point.length == 1.0
    scorer = Scorer.for_env("ccdst-v0")
    metrics = scorer.score(points)
    # the first command is delivered, the second misses 4 of treasure on a range of 4
    assert metrics["fidelity"] == 0.5
    assert metrics["mean_shortfall"] == pytest.approx((0.0 + 4.0 / 4.0) / 2)
    plain = indicators(np.array([[-1.0, 1.0]] * 2), envs.REF_POINTS["ccdst-v0"], 50, envs.known_front("ccdst-v0"))
    assert metrics["hypervolume"] == plain["hypervolume"] == pytest.approx(6.0 * 1.0)
    # one list of seeds per command is honoured too
    per_command = evaluate_commands(down, env, commands, [[3], [4, 5, 6]])
    assert [len(p.achieved_returns) for p in per_command] == [1, 3]
    with pytest.raises(ValueError, match="seed lists"):
        evaluate_commands(down, env, commands, [[3]])
    env.close()


def test_weight_conditioned_results_get_no_fidelity() -> None:
    scorer = Scorer.for_env("ccdst-v0")
    metrics = scorer.score_returns(np.array([[-1.0, 1.0]]))
    assert "fidelity" not in metrics and metrics["hypervolume"] == pytest.approx(6.0)
    with pytest.raises(ValueError, match="reference point"):
        Scorer.for_env("no-such-env-v0")


def test_several_environments_give_the_rollouts_of_one_after_the_other() -> None:
    """evaluate_commands on a list of environments runs the rollouts in lock-step, a chunk of
    len(envs) at a time, and gets exactly what one environment gets one after the other: on the
    stochastic mountain car (the seed moves the start), more jobs than environments, several seeds
    per command, a real trained-for-a-moment network."""
    from agent.config import preset_config
    from agent.pcn import PCNTrainer

    trainer = PCNTrainer(
        preset_config("mo-mountaincarcontinuous-v0", total_timesteps=0, num_er_episodes=2, num_step_episodes=3)
    )
    trainer.collect(2, commands=None)
    for _ in range(5):
        trainer.update()
    commands = [(np.array([-40.0, -5.0]), 40.0), (np.array([-80.0, -2.0]), 80.0), (np.array([-10.0, -1.0]), 10.0)]
    seeds = [[1, 2], [3], [4, 5, 6]]  # 6 episodes on 3 environments: two chunks
    one_env = evaluate_commands(trainer.policy, trainer.eval_env, commands, seeds, max_steps=120)
    several = evaluate_commands(trainer.policy, trainer.envs, commands, seeds, max_steps=120)
    assert [p.achieved_returns for p in several] == [p.achieved_returns for p in one_env]
    assert [p.length for p in several] == [p.length for p in one_env]
    # the seeds matter here, so equal results are not a coincidence of a deterministic task
    assert len({tuple(r) for p in one_env for r in p.achieved_returns}) > 1
    trainer.close()


def test_recorded_trajectories_are_the_rollouts_steps() -> None:
    """With a trajectories list, evaluate_commands appends each rollout's observations, actions and
    rewards: their rewards sum to the achieved return, their length is the episode's, the actions
    are the policy's, on one environment as on several."""
    commands = [(np.array([-1.0, 1.0]), 2.0), (np.array([-3.0, 5.0]), 4.0)]
    for env in (make_env("ccdst-v0"), [make_env("ccdst-v0"), make_env("ccdst-v0")]):
        recorded: list = []
        points = evaluate_commands(ConstantPolicy(1.0), env, commands, [[0], [1]], trajectories=recorded)
        assert len(recorded) == 2
        for point, trajectory in zip(points, recorded, strict=True):
            length = int(point.length)
            assert trajectory.observations.shape == (length, 2) and trajectory.observations.dtype == np.float32
            np.testing.assert_allclose(trajectory.rewards.sum(axis=0), point.achieved_return, rtol=1e-6)
            np.testing.assert_array_equal(trajectory.actions, np.ones((length, 1), np.float32))


# --------------------------------------------------------------------------- settling a front
class EchoEnv(gym.Env):
    """One step whose reward vector is the action: what a policy delivers is what it does."""

    observation_space = gym.spaces.Box(0.0, 1.0, (1,), dtype=np.float32)
    action_space = gym.spaces.Box(-20.0, 20.0, (2,), dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool, bool, dict]:
        return np.zeros(1, dtype=np.float32), np.asarray(action, dtype=np.float32), True, False, {}


class RoundingPolicy:
    """Delivers the second objective as asked; the first rounded down below 7, asked 7-8 it gets 4
    less, 8-9.5 two less, from 9.5 on always 8: commands it misses, some of which settle."""

    reward_dim = 2
    continuous = True
    max_return = np.array([20.0, 20.0], dtype=np.float32)

    def act(self, observation: np.ndarray, desired_return: np.ndarray, desired_horizon: np.ndarray) -> np.ndarray:
        asked = desired_return[:, 0].astype(np.float64)
        first = np.where(
            asked >= 9.5, 8.0, np.where(asked >= 8.0, asked - 2.0, np.where(asked >= 7.0, asked - 4.0, np.floor(asked)))
        )
        return np.stack([first, desired_return[:, 1]], axis=1).astype(np.float32)


def test_settling_replaces_missed_commands_by_nearby_ones_delivered_and_never_shrinks_the_front() -> None:
    env = EchoEnv()
    policy = RoundingPolicy()
    commands = [(np.array(c, dtype=np.float64), 1.0) for c in ([0.0, 10.0], [5.8, 5.0], [9.9, 1.0], [9.0, 0.5])]
    points = evaluate_commands(policy, env, commands, [0])
    achieved = [p.achieved_return for p in points]
    assert achieved == [[0.0, 10.0], [5.0, 5.0], [8.0, 1.0], [7.0, 0.5]]
    # ranges 9.9 and 9.5: only the first is delivered (the others short by 0.08, 0.19 and 0.20 of 9.9)
    assert fidelity(np.array([c for c, _ in commands]), np.array(achieved))["fidelity"] == 0.25
    ref = np.array([-1.0, -1.0])

    settled, outcomes, spent = settle_commands(policy, env, commands, points, lambda n: [0], 4, ref_point=ref)
    asked = [[float(x) for x in c] for c, _ in settled]
    # (5.8, 5): lowered to half the tolerance above its outcome, 5 + 0.025 * 9.9, which it delivers (5, 5)
    assert asked[1] == pytest.approx([5.2475, 5.0]) and outcomes[1].achieved_return == [5.0, 5.0]
    # (9.9, 1): 8.2475 and 8 get 6.2475 and 6 (missed); 6, asked, gets 6, but in place of (8, 1) that
    # shrinks the front, so the command stays as it was, missed, with its outcome
    assert asked[2] == [9.9, 1.0] and outcomes[2].achieved_return == [8.0, 1.0]
    # (9, 0.5): 7.2475 and 7 get 3.2475 and 3; 3, asked in the third round, gets 3: delivered, and the
    # outcome it replaces, (7, 0.5), is dominated by (8, 1), so the front loses nothing
    assert asked[3] == [3.0, 0.5] and outcomes[3].achieved_return == [3.0, 0.5]
    assert asked[0] == [0.0, 10.0] and outcomes[0] is points[0]
    # one-step rollouts: 3 tries in the first round, 2 in the second and third, 1 in the fourth
    assert spent == 8
    for (command, horizon), point in zip(settled, outcomes, strict=True):
        assert point.desired_return == [float(x) for x in command] and point.desired_horizon == horizon
    assert evaluate_commands(policy, env, settled, [0]) == outcomes  # each point is its command's rollout
    assert fidelity(np.array([c for c, _ in settled]), np.array([p.achieved_return for p in outcomes]))[
        "fidelity"
    ] == pytest.approx(0.75)
    before = hypervolume(np.array(achieved), ref)
    assert hypervolume(np.array([p.achieved_return for p in outcomes]), ref) == pytest.approx(before)

    # without a reference point only the same trade-off (within the tolerance) replaces a miss
    settled, outcomes, _ = settle_commands(policy, env, commands, points, lambda n: [0], 4)
    assert [[float(x) for x in c] for c, _ in settled][3] == [9.0, 0.5]
    # no rounds, nothing asked again
    assert settle_commands(policy, env, commands, points, lambda n: [0], 0) == (commands, points, 0)
    with pytest.raises(ValueError, match="rounds must be >= 0"):
        settle_commands(policy, env, commands, points, lambda n: [0], -1)


def test_nearby_horizons_step_two_percent_either_way_the_longer_first_and_never_below_one() -> None:
    assert nearby_horizons(200.0, 6) == [204.0, 196.0, 208.0, 192.0, 212.0, 188.0]
    assert nearby_horizons(15.0, 5) == [16.0, 14.0, 17.0, 13.0, 18.0]  # at least one step
    assert nearby_horizons(2.0, 4) == [3.0, 1.0, 4.0, 5.0]  # nothing below one step, nothing twice
    assert nearby_horizons(112.0, 0) == []


class HorizonPolicy:
    """Delivers the second objective as asked; the first only at horizon 3 (exactly as asked), two
    less at any other horizon: a policy whose outcome swings with the horizon it is given."""

    reward_dim = 2
    continuous = True
    max_return = np.array([20.0, 20.0], dtype=np.float32)

    def act(self, observation: np.ndarray, desired_return: np.ndarray, desired_horizon: np.ndarray) -> np.ndarray:
        at_three = np.asarray(desired_horizon, dtype=np.float64).reshape(-1) == 3.0
        first = np.where(at_three, desired_return[:, 0], desired_return[:, 0] - 2.0)
        return np.stack([first, desired_return[:, 1]], axis=1).astype(np.float32)


def test_settling_asks_a_missed_command_as_it_is_at_nearby_horizons_first() -> None:
    env = EchoEnv()
    policy = HorizonPolicy()
    # the range of the first objective is 10: asked at horizon 1, (10, 0) gets (8, 0), short by 0.2
    commands = [(np.array(c, dtype=np.float64), 1.0) for c in ([10.0, 0.0], [0.0, 10.0])]
    points = evaluate_commands(policy, env, commands, [0])
    assert [p.achieved_return for p in points] == [[8.0, 0.0], [-2.0, 10.0]]
    ref = np.array([-5.0, -5.0])

    # horizons 2 then 3 (nearby_horizons(1, 2)): the second try delivers each command as it was asked
    settled, outcomes, spent = settle_commands(
        policy, env, commands, points, lambda n: [0], 4, ref_point=ref, horizons=2
    )
    assert [([float(x) for x in c], h) for c, h in settled] == [([10.0, 0.0], 3.0), ([0.0, 10.0], 3.0)]
    assert [p.achieved_return for p in outcomes] == [[10.0, 0.0], [0.0, 10.0]]
    assert spent == 4  # two one-step tries for each command, no lowering round needed
    assert evaluate_commands(policy, env, settled, [0]) == outcomes

    # one horizon (2) is not enough, and lowering never is: away from horizon 3 every try gets two less
    # than it asks (8.25 -> 6.25, 8 -> 6, 6 -> 4, 4 -> 2), so both commands stay as they were, missed
    settled, outcomes, spent = settle_commands(
        policy, env, commands, points, lambda n: [0], 4, ref_point=ref, horizons=1
    )
    assert settled == commands and outcomes == points
    assert spent == 2 + 4 * 2  # one horizon each, then four lowering rounds of two commands
    # without horizons the lowering alone: the same, with the horizon tries' steps saved
    assert settle_commands(policy, env, commands, points, lambda n: [0], 4, ref_point=ref) == (commands, points, 8)
    with pytest.raises(ValueError, match="horizons must be >= 0"):
        settle_commands(policy, env, commands, points, lambda n: [0], 4, horizons=-1)
