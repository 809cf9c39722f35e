"""`pcn compare`: result files from one evaluator, skipping what exists, and the sampled-command
evaluation drawn alike for both PCNs."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np
import pytest
import torch

from agent import compare
from agent.config import preset_config
from agent.envs import CCDST_TRUE_HYPERVOLUME


def test_sampled_commands_follow_pcns_rule_and_are_the_same_for_a_seed() -> None:
    base = [(np.array([-1.0, 1.0], np.float32), 1.0), (np.array([-3.0, 5.0], np.float32), 3.0)]
    commands = compare.with_samples(base, "ccdst-v0", seed=4, samples=50)
    again = compare.with_samples(base, "ccdst-v0", seed=4, samples=50)
    assert len(commands) == 52 and commands[:2] == base
    assert all(np.array_equal(a[0], b[0]) and a[1] == b[1] for a, b in zip(commands, again, strict=True))
    spread = np.array([1.0, 2.0])  # the standard deviation of the two base returns
    max_return = np.array(preset_config("ccdst-v0").max_return)
    for desired, horizon in commands[2:]:
        # one of the base commands with at most one objective raised by up to one standard deviation,
        # capped at max_return, and the preset's horizon decrement (1 on ccdst-v0, at least 1)
        matches = [
            (r, h)
            for r, h in base
            if max(h - 1, 1) == horizon
            and np.all(desired >= np.minimum(r, max_return) - 1e-6)
            and np.sum(desired > r + 1e-6) <= 1
            and np.all(desired <= np.minimum(r + spread, max_return) + 1e-6)
        ]
        assert matches, (desired, horizon)
    assert compare.with_samples(base, "ccdst-v0", seed=4, samples=0) == base
    assert compare.with_samples([], "ccdst-v0", seed=4, samples=10) == []


def test_compare_writes_result_files_and_skips_them_next_time(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = argparse.Namespace(
        algorithms=["pcn", "pcn-sampled"],
        envs=["ccdst-v0"],
        seeds=[0],
        steps=1500,
        out=tmp_path,
        force=False,
        pcn_set=[],
        name=None,
    )
    assert compare.run_compare(args) == 0
    assert "2 results wanted, 0 present, 2 to run" in capsys.readouterr().out
    plain = json.loads((tmp_path / "ccdst-v0" / "pcn-seed0.json").read_text())
    sampled = json.loads((tmp_path / "ccdst-v0" / "pcn-sampled-seed0.json").read_text())
    assert plain["algorithm"] == "pcn" and plain["steps"] >= 1500 and plain["env"] == "ccdst-v0"
    assert "--algorithms pcn --envs ccdst-v0 --seeds 0 --steps 1500" in plain["command"]
    # the same training (same seed and budget), evaluated on more commands: a superset of points
    assert len(sampled["points"]) == len(plain["points"]) + compare.SAMPLED_COMMANDS
    assert sampled["points"][: len(plain["points"])] == plain["points"]
    assert sampled["metrics"]["hypervolume"] >= plain["metrics"]["hypervolume"]
    assert 0.5 * CCDST_TRUE_HYPERVOLUME < plain["metrics"]["hypervolume"] <= CCDST_TRUE_HYPERVOLUME + 1e-6
    assert compare.run_compare(args) == 0
    assert "2 results wanted, 2 present, 0 to run" in capsys.readouterr().out


def test_a_pcn_variant_is_trained_with_its_fields_and_filed_under_its_name(tmp_path: Path) -> None:
    pairs = ['action_head="bins"', "quantize_actions=true", "action_bins=11", "eval_every=200"]
    args = argparse.Namespace(
        algorithms=["pcn"],
        envs=["ccdst-v0"],
        seeds=[1],
        steps=600,
        out=tmp_path,
        force=False,
        pcn_set=pairs,
        name="pcn-q",
    )
    assert compare.run_compare(args) == 0
    result = json.loads((tmp_path / "ccdst-v0" / "pcn-q-seed1.json").read_text())
    assert result["algorithm"] == "pcn-q" and result["hyperparameters"]["action_head"] == "bins"
    assert result["hyperparameters"]["quantize_actions"] is True and result["hyperparameters"]["action_bins"] == 11
    # a variant's own evaluation cadence replaces the curve's default (a tenth of the budget)
    assert result["hyperparameters"]["eval_every"] == 200 and len(result["curve"]) >= 3
    assert "--pcn-set 'action_head=\"bins\"'" in result["command"] and result["command"].endswith("--name pcn-q")
    # the evaluation asked commands, so the file carries fidelity next to hypervolume, and so does the curve
    assert 0.0 <= result["metrics"]["fidelity"] <= 1.0 and "fidelity" in result["curve"][-1]
    assert not (tmp_path / "ccdst-v0" / "pcn-seed1.json").exists()
    for bad in (["no_such_field=1"], ["action_head"]):
        with pytest.raises(Exception, match="FIELD=VALUE"):
            compare.run_compare(argparse.Namespace(**{**vars(args), "pcn_set": bad}))
    with pytest.raises(Exception, match="--name"):
        compare.run_compare(argparse.Namespace(**{**vars(args), "name": None}))


def test_morl_pcn_keeping_its_best_returns_its_best_evaluation() -> None:
    from agent.compare import run_morl_pcn
    from agent.envs import REF_POINTS
    from agent.metrics import hypervolume

    torch.set_num_threads(1)
    result = run_morl_pcn("ccdst-v0", 0, 1_500, keep_best=True)
    curve = [c["hypervolume"] for c in result.curve]
    assert len(curve) >= 5  # every 150 steps, and once at the end
    achieved = np.array([p["achieved_return"] for p in result.points])
    # the returned network, asked the kept commands again, gives the best evaluation's front back
    assert hypervolume(achieved, np.asarray(REF_POINTS["ccdst-v0"])) == pytest.approx(max(curve))
    # the evaluations' rollouts were charged: the last one ends where the run's step count does
    assert result.curve[-1]["step"] == result.steps > 1_500
    assert result.hyperparameters["keep_best"] is True


def test_morl_pcn_as_shipped_records_a_curve_without_changing_its_training() -> None:
    from agent.compare import run_morl_pcn

    torch.set_num_threads(1)
    plain = run_morl_pcn("ccdst-v0", 0, 1_500, curve_points=0)
    traced = run_morl_pcn("ccdst-v0", 0, 1_500)
    assert plain.curve == []
    # the curve's rollouts are greedy and uncharged: the same steps, the same network, the same front
    # (which needs its warm-up's action draws seeded: unseeded, two runs of a seed differ)
    assert traced.steps == plain.steps and traced.points == plain.points
    steps = [c["step"] for c in traced.curve]
    assert len(steps) >= 6 and steps == sorted(steps) and steps[-1] == traced.steps
    assert all(c["step"] < traced.steps for c in traced.curve[:-1])
    # the last point is the returned front, scored as the result is
    last = compare._score(traced.points, "ccdst-v0")
    assert traced.curve[-1]["hypervolume"] == pytest.approx(last["hypervolume"])
    assert traced.curve[-1]["fidelity"] == pytest.approx(last["fidelity"])
    assert traced.hyperparameters["keep_best"] is False


def test_capql_runs_of_a_seed_repeat(caplog: pytest.LogCaptureFixture) -> None:
    from agent.compare import run_capql

    torch.set_num_threads(1)
    # 1,000 warm-up steps (action-space draws), then 200 updates on batches its replay buffer draws
    # with Python's global `random.sample`: unseeded, the two runs' fronts differ from the first update
    with caplog.at_level(logging.INFO, logger="agent.compare"):
        first = run_capql("ccdst-v0", 0, 1_200)
    second = run_capql("ccdst-v0", 0, 1_200)
    assert first.steps == second.steps == 1_200
    assert first.points == second.points
    assert first.curve == second.curve and len(first.curve) == 10
    # each curve point is logged as it is measured (a long run writes its file only at the end)
    logged = [r.getMessage() for r in caplog.records if r.name == "agent.compare"]
    assert len(logged) == 10
    assert logged[-1].startswith("ccdst-v0, 1200 steps: hypervolume ")
    assert f"hypervolume {first.curve[-1]['hypervolume']:.4g}," in logged[-1]


def test_a_pcn_run_off_its_presets_cadence_says_so(caplog: pytest.LogCaptureFixture) -> None:
    """keep_best keeps the best evaluation it sees, so a compare run evaluated at the curve's cadence
    (a tenth of the budget) is not `pcn train`'s run of the same seed; the harness says so and how to match."""
    preset_every = preset_config("ccdst-v0").eval_every
    assert preset_config("ccdst-v0").keep_best and preset_every == 5000
    with caplog.at_level(logging.WARNING, logger="agent.compare"):
        compare.run_pcn("ccdst-v0", seed=0, steps=400)
    warned = [r.getMessage() for r in caplog.records if r.name == "agent.compare" and r.levelno == logging.WARNING]
    assert warned == [
        "ccdst-v0, seed 0: evaluating every 40 steps, the preset's pcn train every 5000; with keep_best the kept "
        "network may differ from pcn train's on the same seed (--pcn-set eval_every=5000 matches it)"
    ]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="agent.compare"):
        compare.run_pcn("ccdst-v0", seed=0, steps=400, overrides={"eval_every": preset_every})
        compare.run_pcn("ccdst-v0", seed=0, steps=400, overrides={"eval_every": 100, "keep_best": False})
    assert not [r for r in caplog.records if r.name == "agent.compare" and r.levelno == logging.WARNING]
