"""The bundled checkpoints' fronts are what this code's rollouts give: a click on a dot of a
deterministic task replays that dot exactly. A change to how the policy is called (the batched
rollouts' row padding did this once) shows up here; `pcn eval CK --rewrite-front` then brings the
saved front up to date."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agent.cli import evaluate_checkpoint
from agent.reliability import DETERMINISTIC_ENV_IDS

CHECKPOINTS = Path(__file__).resolve().parents[2] / "checkpoints"
DETERMINISTIC = sorted(
    p.name
    for p in CHECKPOINTS.iterdir()
    if (p / "checkpoint.json").is_file()
    and json.loads((p / "checkpoint.json").read_text())["env"]["id"] in DETERMINISTIC_ENV_IDS
)


def test_the_bundle_has_deterministic_checkpoints_to_check() -> None:
    assert {"ccdst-v0", "lunar-lander", "lunar-lander-landings", "mountain-car"} <= set(DETERMINISTIC)


@pytest.mark.slow
@pytest.mark.parametrize("name", DETERMINISTIC)
def test_a_bundled_front_replays_exactly(name: str) -> None:
    saved = json.loads((CHECKPOINTS / name / "front.json").read_text())["points"]
    evaluation = evaluate_checkpoint(CHECKPOINTS / name, 1, 0)
    replayed = evaluation["points"]
    assert [(p["desired_return"], p["desired_horizon"]) for p in replayed] == [
        (p["desired_return"], p["desired_horizon"]) for p in saved
    ]
    # Each objective to 1% of the front's range on it. On the CPU that evaluated a front the replay is
    # exact to float32 rounding (a front saved by training sums rewards in another order); on another
    # CPU the network's last bits can differ (BLAS picks its kernels by the CPU): on an AMD EPYC,
    # lunar-lander-landings' front, evaluated on an earlier machine, replays its 1,000-step episodes
    # up to 0.44% of a range (0.5 of a shaping unit) away, in the same number of steps. An episode that went another
    # way (a changed policy call did this once) ends at another step or differs by whole rewards.
    returns = [p["achieved_return"] for p in saved]
    tolerance = [max(1e-5, 0.01 * (max(column) - min(column))) for column in zip(*returns, strict=True)]
    for point, again in zip(saved, replayed, strict=True):
        assert again["length"] == point["length"], point["desired_return"]
        for k, (value, expected) in enumerate(zip(again["achieved_return"], point["achieved_return"], strict=True)):
            assert abs(value - expected) <= tolerance[k], (point["desired_return"], k, value, expected)
    metrics = json.loads((CHECKPOINTS / name / "checkpoint.json").read_text())["metrics"]
    assert metrics["hypervolume"] == pytest.approx(evaluation["metrics"]["hypervolume"], rel=1e-3)
