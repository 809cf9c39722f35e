"""Reliability: N runs of one command equal the evaluator's rollouts over the same seeds, and the
condition counts are the runs' own counts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agent.checkpoint import load_checkpoint
from agent.evaluation import evaluate_command
from agent.reliability import MAX_RUNS, Condition, assess_command, iter_runs, preset_conditions, run_seeds

ROOT = Path(__file__).resolve().parents[2]
STOCHASTIC_CAR = ROOT / "checkpoints" / "mountain-car-stochastic"


def test_a_deterministic_task_gives_the_same_run_every_seed(ccdst_checkpoint: Path) -> None:
    checkpoint = load_checkpoint(ccdst_checkpoint)
    point = checkpoint.front.points[0]
    env = checkpoint.make_env()
    desired = np.array(point.desired_return, dtype=np.float32)
    result = assess_command(
        checkpoint.policy,
        checkpoint.make_env,
        checkpoint.env_id,
        desired,
        point.desired_horizon,
        3,
        4,
        [Condition(1, ">", 0.5)],
    )
    evaluated = evaluate_command(checkpoint.policy, env, desired, point.desired_horizon, run_seeds(3, 4))
    assert [run.seed for run in result.runs] == [3, 4, 5, 6]
    assert [run.achieved_return for run in result.runs] == evaluated.achieved_returns
    assert result.identical and result.deterministic_env
    treasure_found = evaluated.achieved_returns[0][1] > 0.5
    assert result.held_counts == [4 if treasure_found else 0]


def test_a_stochastic_task_spreads_and_the_counts_are_the_runs_own() -> None:
    checkpoint = load_checkpoint(STOCHASTIC_CAR)
    assert checkpoint.env_id == "mo-mountaincarcontinuous-v0"
    point = max(checkpoint.front.points, key=lambda p: p.achieved_return[0])  # the fastest climb
    desired = np.array(point.desired_return, dtype=np.float32)
    env = checkpoint.make_env()
    seeds = run_seeds(0, 8)
    evaluated = evaluate_command(checkpoint.policy, env, desired, point.desired_horizon, seeds)
    achieved = np.array(evaluated.achieved_returns)
    threshold = float(np.median(achieved[:, 0]))
    conditions = [Condition(0, ">=", threshold, "fast"), Condition("length", "<=", 999)]
    result = assess_command(
        checkpoint.policy, checkpoint.make_env, checkpoint.env_id, desired, point.desired_horizon, 0, 8, conditions
    )
    np.testing.assert_array_equal(result.achieved(), achieved)
    assert not result.identical and not result.deterministic_env  # the start position is drawn from the seed
    assert result.held_counts == [int(np.sum(achieved[:, 0] >= threshold)), 8]
    assert np.mean([run.length for run in result.runs]) == evaluated.length
    # In lock-step batches of 3 (three batches, the last one short): the same runs, in seed order.
    batched = list(
        iter_runs(checkpoint.policy, checkpoint.make_env, desired, point.desired_horizon, seeds, batch_size=3)
    )
    assert [run.achieved_return for run in batched] == evaluated.achieved_returns
    assert [run.seed for run in batched] == seeds
    assert all(run.held[1] for run in result.runs)


def test_conditions_compare_describe_and_refuse_what_they_cannot_check() -> None:
    lands = preset_conditions("mo-lunar-lander-continuous-v3")[0]
    assert lands.holds([100.0, 5.0, -3.0, 0.0], 200) and not lands.holds([0.0, 5.0, -3.0, 0.0], 1000)
    assert lands.describe(["landing", "shaping", "main", "side"]) == "lands (landing > 0)"
    assert preset_conditions("mo-lunar-lander-continuous-deterministic-v0")[0] == lands
    assert preset_conditions("ccdst-v0") == []
    time_above = Condition(0, ">", -150)
    assert time_above.holds([-149.0, -3.0], 149) and not time_above.holds([-150.0, -3.0], 150)
    assert time_above.describe(["time", "fuel"]) == "time > -150"
    assert Condition("length", "<=", 10).holds([0.0], 10) and not Condition("length", "<", 10).holds([0.0], 10)
    with pytest.raises(ValueError, match="comparison"):
        Condition(0, "=", 1.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="finite"):
        Condition(0, ">", float("nan"))
    with pytest.raises(ValueError, match="objective index"):
        Condition(True, ">", 1.0)


def test_the_run_count_and_the_objectives_are_bounded(ccdst_checkpoint: Path) -> None:
    checkpoint = load_checkpoint(ccdst_checkpoint)
    make_env = checkpoint.make_env
    desired = np.array([-3.0, 3.0], dtype=np.float32)
    with pytest.raises(ValueError, match=f"between 1 and {MAX_RUNS}"):
        assess_command(checkpoint.policy, make_env, checkpoint.env_id, desired, 3, 0, MAX_RUNS + 1)
    with pytest.raises(ValueError, match="objective 2"):
        assess_command(checkpoint.policy, make_env, checkpoint.env_id, desired, 3, 0, 2, [Condition(2, ">", 0.0)])
