"""The one evaluator: front points from real rollouts, and the fidelity indicator on hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

import agent.envs as envs
from agent.evaluation import (
    Scorer,
    command_shortfall,
    evaluate_commands,
    fidelity,
    objective_range,
)
from agent.metrics import indicators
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
