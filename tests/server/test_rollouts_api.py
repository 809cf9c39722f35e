"""One-shot rollouts: POST a command, get what each episode achieved (as `pcn eval` would)."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from server_helpers import CCDST, LANDER, AppFactory, Trained, strict_json

from agent.cli import evaluate_checkpoint

URL = f"/api/checkpoints/{CCDST}/rollouts"


def test_achieved_returns_match_pcn_eval(client: TestClient, trained: Trained) -> None:
    evaluated = evaluate_checkpoint(trained.checkpoint(CCDST), episodes=2, seed=5)["points"]
    for point in evaluated:
        body = {
            "desired_return": point["desired_return"],
            "desired_horizon": point["desired_horizon"],
            "seed": 5,
            "episodes": 2,
        }
        response = client.post(URL, json=body)
        assert response.status_code == 200, response.text
        result = strict_json(response.text)
        assert [e["seed"] for e in result["episodes"]] == [5, 6]
        assert result["achieved_return"] == pytest.approx(point["achieved_return"], abs=1e-6)
        assert result["desired_horizon"] == int(point["desired_horizon"])


def test_lander_rollout(client: TestClient) -> None:
    response = client.post(
        f"/api/checkpoints/{LANDER}/rollouts", json={"desired_return": [0, 50, -10, -10], "desired_horizon": 300}
    )
    assert response.status_code == 200
    episode = response.json()["episodes"][0]
    assert len(episode["achieved_return"]) == 4 and episode["length"] >= 1


def test_random_seed(client: TestClient) -> None:
    response = client.post(URL, json={"desired_return": [-3, 3], "desired_horizon": 3, "seed": None})
    assert response.status_code == 200 and response.json()["episodes"][0]["seed"] is None


@pytest.mark.parametrize(
    ("body", "fragment"),
    [
        ({"desired_return": [-1.0], "desired_horizon": 3}, "needs 2 values (time, treasure)"),
        ({"desired_return": [-1.0, 2.0, 3.0], "desired_horizon": 3}, "needs 2 values"),
        ({"desired_return": [], "desired_horizon": 3}, "desired_return"),
        ({"desired_return": [float("nan"), 1.0], "desired_horizon": 3}, "finite"),
        ({"desired_return": [float("inf"), 1.0], "desired_horizon": 3}, "finite"),
        ({"desired_return": [1e12, 1.0], "desired_horizon": 3}, "less than or equal"),
        ({"desired_return": ["a", 1.0], "desired_horizon": 3}, "valid number"),
        ({"desired_return": [-1.0, 1.0], "desired_horizon": 0}, "greater than or equal to 1"),
        ({"desired_return": [-1.0, 1.0], "desired_horizon": -2}, "greater than or equal to 1"),
        ({"desired_return": [-1.0, 1.0], "desired_horizon": 2.5}, "fractional"),
        ({"desired_return": [-1.0, 1.0], "desired_horizon": True}, "boolean"),
        ({"desired_return": [-1.0, 1.0], "desired_horizon": 2001}, "maximum of 2000"),
        ({"desired_return": [-1.0, 1.0], "desired_horizon": 3, "episodes": 101}, "maximum of 100"),
        ({"desired_return": [-1.0, 1.0], "desired_horizon": 3, "episodes": 0}, "episodes"),
        ({"desired_return": [-1.0, 1.0], "desired_horizon": 3, "seed": -1}, "seed"),
        ({"desired_return": [-1.0, 1.0]}, "desired_horizon: Field required"),
        ({"desired_return": [-1.0, 1.0], "desired_horizon": 3, "extra": 1}, "extra"),
    ],
)
def test_bad_commands_are_422_with_a_message(client: TestClient, body: dict[str, Any], fragment: str) -> None:
    # json.dumps writes NaN and Infinity as JavaScript would never send them, but a client might.
    response = client.post(URL, content=json.dumps(body), headers={"Content-Type": "application/json"})
    assert response.status_code == 422, response.text
    assert fragment in strict_json(response.text)["detail"]


@pytest.mark.parametrize("raw", [b"{not json", b"[]", b"", b'"text"'])
def test_malformed_bodies_are_422(client: TestClient, raw: bytes) -> None:
    response = client.post(URL, content=raw, headers={"Content-Type": "application/json"})
    assert response.status_code == 422
    assert response.json()["detail"]


def test_unknown_checkpoint_is_404(client: TestClient) -> None:
    response = client.post("/api/checkpoints/missing/rollouts", json={"desired_return": [0, 1], "desired_horizon": 1})
    assert response.status_code == 404 and "missing" in response.json()["detail"]


def test_token_is_required_when_set(make_client: AppFactory) -> None:
    client = make_client(token="s3cret")
    body = {"desired_return": [-1, 1], "desired_horizon": 1}
    for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": "Basic czNjcmV0"}):
        response = client.post(URL, json=body, headers=headers)
        assert response.status_code == 401 and response.headers["www-authenticate"] == "Bearer"
    assert client.post(URL, json=body, headers={"Authorization": "Bearer s3cret"}).status_code == 200
    assert client.get("/api/checkpoints").status_code == 200  # reading needs no token


def test_cross_site_posts_are_refused(client: TestClient) -> None:
    body = {"desired_return": [-1, 1], "desired_horizon": 1}
    response = client.post(URL, json=body, headers={"Origin": "http://evil.example"})
    assert response.status_code == 403
    assert client.post(URL, json=body, headers={"Origin": "http://testserver"}).status_code == 200


def test_results_are_finite_json(client: TestClient) -> None:
    result = strict_json(client.post(URL, json={"desired_return": [-6, 6], "desired_horizon": 6}).text)
    assert all(np.isfinite(result["achieved_return"]))
