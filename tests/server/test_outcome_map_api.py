"""The outcome map over REST: a grid of commands streamed as NDJSON, each cell equal to `pcn eval`'s
rollout of its command (run_episode), cached once complete, bad requests refused with reasons."""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from server_helpers import CCDST, LANDER, AppFactory, Trained, strict_json

from agent.checkpoint import load_checkpoint
from agent.evaluation import objective_range, run_episode, worst_shortfalls
from agent.outcome_map import MapCell
from server.app import create_app
from server.outcome_maps import MapCache
from server.protocol import MAX_MAP_CELLS
from server.settings import Settings

REPO = Path(__file__).resolve().parents[2]


def stream(client: TestClient, checkpoint: str, body: dict[str, Any]) -> list[dict[str, Any]]:
    with client.stream("POST", f"/api/checkpoints/{checkpoint}/outcome-map", json=body) as response:
        assert response.status_code == 200, response.read()
        assert response.headers["content-type"].startswith("application/x-ndjson")
        return [strict_json(line) for line in response.iter_lines() if line]


def cells_of(lines: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [cell for line in lines if line["type"] == "map_cells" for cell in line["cells"]]


def assert_cells_are_their_rollouts(trained: Trained, name: str, cells: list[dict[str, Any]]) -> None:
    checkpoint = load_checkpoint(trained.checkpoint(name))
    env = checkpoint.make_env()
    front = np.array([p.desired_return for p in checkpoint.front.points])
    for cell in cells:
        desired = np.array(cell["desired_return"], dtype=np.float32)
        achieved, length = run_episode(checkpoint.policy, env, desired, cell["desired_horizon"], seed=0, max_steps=5000)
        assert cell["achieved_return"] == achieved.tolist()
        assert cell["length"] == length
        shortfall = worst_shortfalls(desired, achieved, objective_range(front))[0]
        assert cell["shortfall"] == pytest.approx(shortfall)


def test_a_ccdst_map_streams_every_cell_and_is_cached(client: TestClient, trained: Trained) -> None:
    body = {"columns": 4, "rows": 3, "seed": 0}
    lines = stream(client, CCDST, body)
    head, done = lines[0], lines[-1]
    assert head["type"] == "map" and not head["cached"] and head["cells"] == 12
    assert (head["x_objective"], head["y_objective"]) == (0, 1)
    assert len(head["x_values"]) == 4 and len(head["y_values"]) == 3
    assert done == {"type": "map_done", "cells": 12, "seconds": done["seconds"], "cached": False}
    cells = cells_of(lines)
    assert sorted(c["index"] for c in cells) == list(range(12))
    assert [line["finished"] for line in lines if line["type"] == "map_cells"][-1] == 12
    for cell in cells:
        assert cell["index"] == cell["row"] * 4 + cell["column"]
        assert cell["desired_return"] == pytest.approx(
            [head["x_values"][cell["column"]], head["y_values"][cell["row"]]]
        )
    assert_cells_are_their_rollouts(trained, CCDST, cells)

    again = stream(client, CCDST, body)
    assert again[0]["cached"] and again[-1]["cached"] and again[-1]["seconds"] == 0
    assert sorted(cells_of(again), key=lambda c: c["index"]) == sorted(cells, key=lambda c: c["index"])
    # another seed is another map
    assert not stream(client, CCDST, {**body, "seed": 1})[0]["cached"]


def test_a_lander_map_holds_the_other_objectives_at_a_front_point(client: TestClient, trained: Trained) -> None:
    checkpoint = load_checkpoint(trained.checkpoint(LANDER))
    held = checkpoint.front.points[-1].desired_return
    body = {"x_objective": 1, "y_objective": 2, "columns": 3, "rows": 2, "held_point": len(checkpoint.front.points) - 1}
    lines = stream(client, LANDER, {**body, "x_range": [0.0, 100.0], "y_range": [-60.0, -10.0]})
    assert lines[0]["x_values"] == [0.0, 50.0, 100.0] and lines[0]["y_values"] == [-60.0, -10.0]
    cells = cells_of(lines)
    assert len(cells) == 6
    for cell in cells:
        assert cell["desired_return"][0] == pytest.approx(held[0]) and cell["desired_return"][3] == pytest.approx(
            held[3]
        )
    assert_cells_are_their_rollouts(trained, LANDER, cells)
    # held values given outright, and one horizon for every cell
    explicit = stream(client, LANDER, {**body, "held_return": [5.0, 0.0, 0.0, -2.0], "desired_horizon": 7})
    for cell in cells_of(explicit):
        assert cell["desired_horizon"] == 7 and cell["length"] <= 5000
        assert (cell["desired_return"][0], cell["desired_return"][3]) == (5.0, -2.0)


@pytest.mark.parametrize(
    ("checkpoint", "body", "status", "message"),
    [
        ("no-such-checkpoint", {}, 404, "no checkpoint"),
        (CCDST, {"columns": 31, "rows": 30}, 422, f"this server's maximum is {MAX_MAP_CELLS}"),
        (CCDST, {"columns": 1000}, 422, "columns"),
        (CCDST, {"x_objective": 2}, 422, "x_objective 2 is not an objective of ccdst-v0"),
        (CCDST, {"x_objective": 1, "y_objective": 1}, 422, "two different objectives"),
        (CCDST, {"x_range": [1.0, 1.0]}, 422, "x_range must be"),
        (CCDST, {"x_range": [0.0]}, 422, "x_range"),
        (CCDST, {"held_return": [1.0, 2.0, 3.0]}, 422, "held_return needs 2 values"),
        (CCDST, {"held_point": 999}, 422, "held_point 999 is not a front point"),
        (CCDST, {"desired_horizon": 5000}, 422, "above this server's maximum"),
        (CCDST, {"seed": -1}, 422, "seed"),
        (CCDST, {"bogus": 1}, 422, "bogus"),
    ],
)
def test_bad_requests_say_what_is_wrong(
    client: TestClient, checkpoint: str, body: dict[str, Any], status: int, message: str
) -> None:
    response = client.post(f"/api/checkpoints/{checkpoint}/outcome-map", json=body)
    assert response.status_code == status, response.text
    assert message in response.json()["detail"]


def test_non_finite_numbers_are_refused(client: TestClient) -> None:
    for text in ('{"x_range": [NaN, 1]}', '{"held_return": [Infinity, 0]}'):
        response = client.post(
            f"/api/checkpoints/{CCDST}/outcome-map", content=text, headers={"Content-Type": "application/json"}
        )
        assert response.status_code == 422, response.text


def test_a_map_needs_a_free_rollout_slot(make_client: AppFactory) -> None:
    client = make_client(max_concurrent_rollouts=1)
    release = threading.Event()
    held = client.app.state.services.runner.submit(release.wait)  # type: ignore[attr-defined]
    try:
        response = client.post(f"/api/checkpoints/{CCDST}/outcome-map", json={"columns": 2, "rows": 2})
        assert response.status_code == 429 and "rollout slots" in response.json()["detail"]
    finally:
        release.set()
        held.result(timeout=10)
    assert len(cells_of(stream(client, CCDST, {"columns": 2, "rows": 2}))) == 4


def test_the_cache_keeps_the_most_recent_maps() -> None:
    cache = MapCache(capacity=2)
    cell = [MapCell(0, np.zeros(2), 1, np.zeros(2), 1, 0.0)]
    cache.put("a", cell)
    cache.put("b", cell)
    assert cache.get("a") is cell  # a is now the most recent
    cache.put("c", cell)
    assert cache.get("b") is None and cache.get("a") is cell and cache.get("c") is cell and len(cache) == 2


def test_the_pages_table_has_the_maps_request_and_messages() -> None:
    from server.protocol import Limits, frontend_description

    table = frontend_description()["outcome_map"]
    assert set(table["messages"]) == {"map", "map_cells", "map_done", "map_error"}
    assert table["messages"]["map_cells"]["cells"]["items"] == {"record": "cell"}
    assert set(table["records"]["cell"]) >= {"index", "achieved_return", "shortfall"}
    assert table["request"]["columns"]["maximum"] == MAX_MAP_CELLS // 2
    assert Limits(max_horizon=1, max_rollout_steps=1, max_episodes=1).max_map_cells == MAX_MAP_CELLS


def test_a_client_that_leaves_stops_the_map(tmp_path: Path) -> None:
    """A 30 x 30 map of the bundled lander (episodes up to 1,000 steps, half a minute of rollouts)
    frees its rollout slot within seconds of the client closing the stream, and is not cached."""
    import httpx
    import uvicorn

    settings = Settings(checkpoints_dir=REPO / "checkpoints", frontend_dir=tmp_path / "none", baselines_dir=None)
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    server = uvicorn.Server(uvicorn.Config(create_app(settings), log_config=None))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [listener]}, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{listener.getsockname()[1]}"
    try:
        deadline = time.monotonic() + 30
        while not server.started:
            assert time.monotonic() < deadline and thread.is_alive(), "the server did not start"
            time.sleep(0.02)
        body = {"columns": 30, "rows": 30, "x_objective": 1, "y_objective": 2}
        with httpx.stream("POST", f"{url}/api/checkpoints/lunar-lander/outcome-map", json=body, timeout=60) as response:
            first = json.loads(next(response.iter_lines()))
            assert first["type"] == "map" and first["cells"] == 900
        left = time.monotonic()
        while httpx.get(f"{url}/api/health", timeout=10).json()["rollouts"]["active"]:
            assert time.monotonic() - left < 5, "the map still holds its slot 5 s after the client left"
            time.sleep(0.05)
        with httpx.stream("POST", f"{url}/api/checkpoints/lunar-lander/outcome-map", json=body, timeout=60) as again:
            assert not json.loads(next(again.iter_lines()))["cached"]
    finally:
        server.should_exit = True
        thread.join(30)


def test_a_map_past_the_wall_clock_limit_ends_with_an_error(make_client: AppFactory) -> None:
    client = make_client(checkpoints_dir=REPO / "checkpoints", max_rollout_seconds=0.3)
    lines = stream(client, "lunar-lander", {"columns": 30, "rows": 30})
    assert lines[-1]["type"] == "map_error"
    assert "max_rollout_seconds is 0.3 s" in lines[-1]["message"] and "of 900 cells" in lines[-1]["message"]
    assert len(cells_of(lines)) < 900
    assert not stream(client, "lunar-lander", {"columns": 2, "rows": 2})[0]["cached"]


BUNDLED = sorted(p.name for p in (REPO / "checkpoints").iterdir() if (p / "checkpoint.json").is_file())


@pytest.mark.parametrize("name", BUNDLED)
def test_every_bundled_checkpoint_gets_a_map(make_client: AppFactory, name: str) -> None:
    """A 2 x 2 map of each bundled checkpoint (2, 3 and 4 objectives; deterministic and not), each
    cell the rollout of its command; the last front point holds the objectives off the axes."""
    client = make_client(checkpoints_dir=REPO / "checkpoints")
    checkpoint = load_checkpoint(REPO / "checkpoints" / name)
    last = len(checkpoint.front.points) - 1
    lines = stream(client, name, {"columns": 2, "rows": 2, "x_objective": 1, "y_objective": 0, "held_point": last})
    assert lines[-1]["type"] == "map_done"
    cells = cells_of(lines)
    assert len(cells) == 4
    held = checkpoint.front.points[last].desired_return
    for cell in cells:
        others = [v for k, v in enumerate(cell["desired_return"]) if k > 1]
        assert others == pytest.approx(held[2:])
    env = checkpoint.make_env()
    for cell in cells:
        desired = np.array(cell["desired_return"], dtype=np.float32)
        achieved, length = run_episode(checkpoint.policy, env, desired, cell["desired_horizon"], seed=0, max_steps=5000)
        assert cell["achieved_return"] == achieved.tolist() and cell["length"] == length
