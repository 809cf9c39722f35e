"""Kept evaluations through the API: listed per run, addressed as `<run id>@<step>` by every
checkpoint route, validated like checkpoints, and confined to the store's runs folder."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from server_helpers import CCDST, LANDER, AppFactory, Trained, receive_until

from agent.checkpoint import WEIGHTS_FILE, load_checkpoint
from agent.evaluation import run_episode
from agent.store import RunStore

RUN = f"{CCDST}-run"  # the session's real `pcn train` run (evaluations every 200 steps)


def _evals_folder(store: Path, run_id: str = RUN) -> Path:
    return store.parent / "runs" / run_id / "evals"


def test_a_runs_kept_evaluations_are_its_evaluations_with_their_fronts(client: Any, trained: Trained) -> None:
    listing = client.get(f"/api/runs/{RUN}/evaluations").json()
    fronts = client.get(f"/api/runs/{RUN}/fronts").json()["fronts"]
    assert listing["keep_evaluations"] == 20
    steps = [e["step"] for e in listing["evaluations"]]
    assert steps == [f["step"] for f in fronts] and len(steps) >= 3  # all kept: fewer than 20
    for kept, logged in zip(listing["evaluations"], fronts, strict=True):
        assert kept["id"] == f"{RUN}@{kept['step']}" and kept["status"] == "ok" and kept["run_id"] == RUN
        front = client.get(f"/api/checkpoints/{kept['id']}/front").json()
        assert [p["achieved_return"] for p in front["points"]] == [p["achieved_return"] for p in logged["points"]]
        assert client.get(f"/api/checkpoints/{kept['id']}").json()["steps"] == kept["step"]
    everything = client.get("/api/evaluations").json()
    assert [e["id"] for e in everything if e["run_id"] == RUN] == [e["id"] for e in listing["evaluations"]]


@pytest.mark.parametrize("run_id", [RUN, f"{LANDER}-run"])  # 2 objectives, and the lander's 4
def test_rolling_out_a_kept_evaluation_runs_that_evaluations_network(
    client: Any, trained: Trained, run_id: str
) -> None:
    first = client.get(f"/api/runs/{run_id}/evaluations").json()["evaluations"][0]
    kept = load_checkpoint(_evals_folder(trained.store_path, run_id) / str(first["step"]))
    env = kept.make_env()
    for point in kept.front.points[:3]:
        body = {"desired_return": point.desired_return, "desired_horizon": round(point.desired_horizon), "seed": 5}
        result = client.post(f"/api/checkpoints/{first['id']}/rollouts", json=body).json()
        achieved, length = run_episode(kept.policy, env, np.array(point.desired_return), point.desired_horizon, 5)
        np.testing.assert_allclose(result["episodes"][0]["achieved_return"], achieved, atol=1e-6)
        assert result["episodes"][0]["length"] == length
        with client.websocket_connect("/ws/rollout") as ws:
            ws.receive_text()  # hello
            ws.send_text(json.dumps({"type": "start", "checkpoint": first["id"], **body}))
            done = receive_until(ws, "done", "error")[-1]
        assert done["type"] == "done" and done["checkpoint"] == first["id"]
        np.testing.assert_allclose(done["achieved_return"], achieved, atol=1e-6)
    env.close()


@pytest.mark.parametrize(
    "bad_id",
    [
        f"{RUN}@05",  # leading zero: not a step folder name
        f"{RUN}@999999",  # no such evaluation
        "no-such-run@200",
        "..@200",
        f"..%2F..%2F{RUN}@200",
        f"{RUN}@200@200",
        ".hidden@200",
    ],
)
def test_ids_that_name_no_kept_evaluation_are_not_found(client: Any, bad_id: str) -> None:
    for path in (f"/api/checkpoints/{bad_id}", f"/api/checkpoints/{bad_id}/front"):
        assert client.get(path).status_code == 404, path


def _store_with_run(tmp_path: Path, trained: Trained, run_id: str) -> Path:
    store = tmp_path / "store.sqlite"
    RunStore(store).create_run("ccdst-v0", {"keep_evaluations": 20}, run_id=run_id)
    shutil.copytree(_evals_folder(trained.store_path), _evals_folder(store, run_id))
    return store


def test_a_tampered_kept_evaluation_is_broken_and_a_symlink_out_is_refused(
    make_client: AppFactory, trained: Trained, tmp_path: Path
) -> None:
    store = _store_with_run(tmp_path, trained, "copied")
    step = sorted(int(p.name) for p in _evals_folder(store, "copied").iterdir())[0]
    weights = _evals_folder(store, "copied") / str(step) / WEIGHTS_FILE
    weights.write_bytes(weights.read_bytes()[:-8] + b"\0" * 8)
    # a run folder that leads out of the runs folder
    outside = tmp_path / "outside" / "evals"
    shutil.copytree(_evals_folder(trained.store_path), outside)
    (store.parent / "runs" / "escape").symlink_to(outside.parent, target_is_directory=True)
    RunStore(store).create_run("ccdst-v0", {}, run_id="escape")
    client = make_client(store_path=store)
    detail = client.get(f"/api/checkpoints/copied@{step}").json()
    assert detail["status"] == "broken" and "sha256" in detail["error"]
    assert f"kept evaluation 'copied@{step}'" in detail["error"]
    assert str(tmp_path) not in detail["error"]  # no server path leaves
    body = {"desired_return": [-1.0, 1.0], "desired_horizon": 1}
    assert client.post(f"/api/checkpoints/copied@{step}/rollouts", json=body).status_code == 409
    assert client.get(f"/api/checkpoints/escape@{step}").status_code == 404
    assert client.get("/api/runs/escape/evaluations").json()["evaluations"] == []
    assert client.get("/api/runs/nobody/evaluations").status_code == 404
