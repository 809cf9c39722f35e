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
    for point, again in zip(saved, replayed, strict=True):
        # to float32 rounding (a front saved by training sums rewards in another order); an episode
        # that went another way differs by whole rewards
        assert again["achieved_return"] == pytest.approx(point["achieved_return"], abs=1e-5), point["desired_return"]
        assert again["length"] == point["length"]
    metrics = json.loads((CHECKPOINTS / name / "checkpoint.json").read_text())["metrics"]
    assert metrics["hypervolume"] == pytest.approx(evaluation["metrics"]["hypervolume"], rel=1e-6)
