"""Reliability over REST: N runs of one command, equal to evaluate_command over the same seeds,
with the conditions counted; more than the server's limit refused with a clear message."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from server_helpers import CCDST, LANDER, AppFactory, Trained, strict_json

from agent.checkpoint import load_checkpoint
from agent.evaluation import evaluate_command
from agent.reliability import MAX_RUNS, run_seeds

ROOT = Path(__file__).resolve().parents[2]
STOCHASTIC = "mountain-car-stochastic"


def _post(client: TestClient, checkpoint: str, body: dict) -> dict:
    response = client.post(f"/api/checkpoints/{checkpoint}/reliability", json=body)
    assert response.status_code == 200, response.text
    return strict_json(response.text)


def test_a_deterministic_task_says_its_runs_are_identical(client: TestClient, trained: Trained) -> None:
    checkpoint = load_checkpoint(trained.checkpoint(CCDST))
    point = checkpoint.front.points[-1]
    body = {
        "desired_return": point.desired_return,
        "desired_horizon": int(point.desired_horizon),
        "seed": 2,
        "runs": 3,
        "conditions": [{"objective": 1, "comparison": ">", "threshold": 0.5, "label": "finds treasure"}],
    }
    result = _post(client, CCDST, body)
    expected = evaluate_command(
        checkpoint.policy,
        checkpoint.make_env(),
        np.array(point.desired_return, dtype=np.float32),
        int(point.desired_horizon),
        run_seeds(2, 3),
    )
    assert [run["seed"] for run in result["runs"]] == [2, 3, 4]
    assert [run["achieved_return"] for run in result["runs"]] == expected.achieved_returns
    assert result["identical"] and result["deterministic_env"]
    found = sum(achieved[1] > 0.5 for achieved in expected.achieved_returns)
    [count] = result["conditions"]
    assert (count["held"], count["runs"]) == (found, 3)
    assert count["description"] == "finds treasure (treasure > 0.5)"


def test_the_stochastic_car_spreads_over_seeds(make_client: AppFactory) -> None:
    client = make_client(checkpoints_dir=ROOT / "checkpoints")
    checkpoint = load_checkpoint(ROOT / "checkpoints" / STOCHASTIC)
    point = checkpoint.front.points[1]
    info = client.get(f"/api/checkpoints/{STOCHASTIC}/reliability").json()
    assert info["env_id"] == "mo-mountaincarcontinuous-v0" and not info["deterministic_env"]
    assert info["max_runs"] == MAX_RUNS
    body = {
        "desired_return": point.desired_return,
        "desired_horizon": int(point.desired_horizon),
        "seed": 0,
        "runs": 6,
        "conditions": [
            {"objective": 0, "comparison": ">", "threshold": -80},
            {"objective": None, "comparison": "<=", "threshold": 100},
        ],
    }
    result = _post(client, STOCHASTIC, body)
    expected = evaluate_command(
        checkpoint.policy,
        checkpoint.make_env(),
        np.array(point.desired_return, dtype=np.float32),
        int(point.desired_horizon),
        run_seeds(0, 6),
    )
    achieved = np.array([run["achieved_return"] for run in result["runs"]])
    np.testing.assert_array_equal(achieved, expected.achieved_returns)
    assert not result["identical"] and len({tuple(row) for row in achieved.tolist()}) > 1
    fast = [count["held"] for count in result["conditions"]]
    assert fast[0] == int(np.sum(achieved[:, 0] > -80))
    assert fast[1] == sum(run["length"] <= 100 for run in result["runs"])
    assert [c["description"] for c in result["conditions"]] == ["time > -80", "steps <= 100"]


def test_lander_presets_and_limits(client: TestClient) -> None:
    info = client.get(f"/api/checkpoints/{LANDER}/reliability").json()
    assert info["preset_conditions"][0] == {"objective": 0, "comparison": ">", "threshold": 0.0, "label": "lands"}
    assert info["deterministic_env"]
    assert client.get("/api/limits").json()["max_reliability_runs"] == MAX_RUNS
    url = f"/api/checkpoints/{CCDST}/reliability"
    too_many = client.post(url, json={"desired_return": [-3, 3], "desired_horizon": 3, "runs": MAX_RUNS + 1})
    assert too_many.status_code == 422
    assert (
        too_many.json()["detail"] == f"runs {MAX_RUNS + 1} is above this server's maximum of {MAX_RUNS} runs a request"
    )
    bad_objective = client.post(
        url,
        json={
            "desired_return": [-3, 3],
            "desired_horizon": 3,
            "runs": 2,
            "conditions": [{"objective": 5, "comparison": ">", "threshold": 0}],
        },
    )
    assert bad_objective.status_code == 422 and "objective 5" in bad_objective.json()["detail"]
    wrong_size = client.post(url, json={"desired_return": [1, 2, 3], "desired_horizon": 3, "runs": 2})
    assert wrong_size.status_code == 422
    assert (
        client.post(
            "/api/checkpoints/nope/reliability", json={"desired_return": [1], "desired_horizon": 1, "runs": 1}
        ).status_code
        == 404
    )


BUNDLED = sorted(p.name for p in (ROOT / "checkpoints").iterdir() if (p / "checkpoint.json").is_file())


@pytest.mark.slow
@pytest.mark.parametrize("name", BUNDLED)
def test_every_bundled_checkpoint_answers_with_evaluate_commands_runs(make_client: AppFactory, name: str) -> None:
    client = make_client(checkpoints_dir=ROOT / "checkpoints")
    checkpoint = load_checkpoint(ROOT / "checkpoints" / name)
    point = min(checkpoint.front.points, key=lambda p: p.length)  # the shortest episode: a quick test
    info = client.get(f"/api/checkpoints/{name}/reliability").json()
    own = [{"objective": 0, "comparison": ">=", "threshold": point.achieved_return[0]}]
    conditions = info["preset_conditions"] or own
    body = {"desired_return": point.desired_return, "desired_horizon": int(point.desired_horizon), "runs": 2}
    result = _post(client, name, {**body, "seed": 1, "conditions": conditions})
    expected = evaluate_command(
        checkpoint.policy,
        checkpoint.make_env(),
        np.array(point.desired_return, dtype=np.float32),
        int(point.desired_horizon),
        run_seeds(1, 2),
    )
    assert [run["achieved_return"] for run in result["runs"]] == expected.achieved_returns
    assert result["identical"] == (expected.achieved_returns[0] == expected.achieved_returns[1])
    if info["deterministic_env"]:
        assert result["identical"]
