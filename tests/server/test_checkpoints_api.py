"""Checkpoints and their fronts: listing, details, hostile folders, folders appearing while serving."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from server_helpers import CCDST, LANDER, AppFactory, Trained, strict_json

from agent.checkpoint import load_checkpoint
from agent.envs import ccdst_true_front


def test_lists_trained_checkpoints_with_metadata(client: TestClient, trained: Trained) -> None:
    response = client.get("/api/checkpoints")
    assert response.status_code == 200
    listing = {item["id"]: item for item in strict_json(response.text)}
    assert set(listing) == {CCDST, LANDER}
    ccdst = listing[CCDST]
    meta = load_checkpoint(trained.checkpoint(CCDST)).meta
    assert ccdst["status"] == "ok" and ccdst["error"] is None
    assert ccdst["env_id"] == "ccdst-v0"
    assert ccdst["objective_names"] == meta.spaces.objective_names == ["time", "treasure"]
    assert ccdst["steps"] == meta.steps
    assert ccdst["metrics"]["hypervolume"] == pytest.approx(meta.metrics["hypervolume"])
    assert listing[LANDER]["reward_dim"] == 4
    assert "path" not in json.dumps(listing)  # a checkpoint is addressed by id only
    assert str(trained.checkpoints_dir) not in response.text


def test_checkpoint_details(client: TestClient) -> None:
    detail = strict_json(client.get(f"/api/checkpoints/{CCDST}").text)
    assert detail["status"] == "ok"
    assert detail["model"]["reward_dim"] == 2
    assert detail["spaces"]["action"]["type"] == "box"
    assert detail["config"]["env_id"] == "ccdst-v0"
    assert len(detail["scaling_factor"]) == 3


@pytest.mark.parametrize("bad_id", ["nope", "..", ".hidden", "a b", "x" * 300])
def test_unknown_checkpoint_is_404(client: TestClient, bad_id: str) -> None:
    for path in (f"/api/checkpoints/{bad_id}", f"/api/checkpoints/{bad_id}/front"):
        response = client.get(path)
        assert response.status_code in (404, 422), path
        assert response.json()["detail"]


def test_path_traversal_is_not_found(client: TestClient) -> None:
    for path in ("/api/checkpoints/..%2F..%2Fetc", "/api/checkpoints/%2E%2E/front"):
        assert client.get(path).status_code == 404


def test_front_matches_front_json(client: TestClient, trained: Trained) -> None:
    front = strict_json(client.get(f"/api/checkpoints/{CCDST}/front").text)
    saved = load_checkpoint(trained.checkpoint(CCDST)).front.points
    assert front["objective_names"] == ["time", "treasure"]
    assert front["ref_point"] == [-7.0, 0.0]
    assert [p["desired_return"] for p in front["points"]] == [p.desired_return for p in saved]
    assert [p["achieved_return"] for p in front["points"]] == [p.achieved_return for p in saved]
    assert front["true_front"] == ccdst_true_front().tolist()
    lander = strict_json(client.get(f"/api/checkpoints/{LANDER}/front").text)
    assert lander["true_front"] is None and len(lander["points"][0]["desired_return"]) == 4


def _write_hostile_folders(root: Path, good: Path) -> None:
    (root / "bad-json").mkdir()
    (root / "bad-json" / "checkpoint.json").write_text("{ not json")
    (root / "empty").mkdir()
    shutil.copytree(good, root / "corrupt-weights")
    weights = root / "corrupt-weights" / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:-40] + b"\x00" * 40)
    shutil.copytree(good, root / "wrong-shape")
    meta_path = root / "wrong-shape" / "checkpoint.json"
    meta = json.loads(meta_path.read_text())
    meta["model"]["hidden_dim"] = 3
    meta_path.write_text(json.dumps(meta))
    shutil.copytree(good, root / "nan-front")
    (root / "nan-front" / "front.json").write_text('{"format_version": 1, "points": [{"desired_return": [NaN, 1]}]}')
    (root / "stray-file.txt").write_text("not a folder")
    (root / ".staging-tmp").mkdir()


def test_hostile_folders_are_listed_as_broken(make_client: AppFactory, checkpoints_copy: Path) -> None:
    _write_hostile_folders(checkpoints_copy, checkpoints_copy / CCDST)
    client = make_client(checkpoints_dir=checkpoints_copy)
    listing = {item["id"]: item for item in strict_json(client.get("/api/checkpoints").text)}
    assert set(listing) == {CCDST, "bad-json", "empty", "corrupt-weights", "wrong-shape", "nan-front"}
    assert listing[CCDST]["status"] == "ok"
    for broken in ("bad-json", "empty", "nan-front"):
        assert listing[broken]["status"] == "broken", broken
    assert "not valid JSON" in listing["bad-json"]["error"]
    assert listing["bad-json"]["error"].startswith("bad-json/checkpoint.json")  # no server paths
    assert "file is missing" in listing["empty"]["error"]
    # Weights are only read when the checkpoint is used; from then on the listing knows.
    for broken, reason in (("corrupt-weights", "sha256"), ("wrong-shape", "shape")):
        detail = client.get(f"/api/checkpoints/{broken}").json()
        assert detail["status"] == "broken" and reason in detail["error"], detail
        rollout = client.post(
            f"/api/checkpoints/{broken}/rollouts", json={"desired_return": [0, 1], "desired_horizon": 2}
        )
        assert rollout.status_code == 409 and reason in rollout.json()["detail"]
    listing = {item["id"]: item for item in client.get("/api/checkpoints").json()}
    assert listing["corrupt-weights"]["status"] == listing["wrong-shape"]["status"] == "broken"
    assert client.get("/api/checkpoints/nan-front/front").status_code == 409
    assert client.get("/api/health").status_code == 200


def test_new_and_removed_folders_show_without_restart(make_client: AppFactory, checkpoints_copy: Path) -> None:
    client = make_client(checkpoints_dir=checkpoints_copy)
    assert [c["id"] for c in client.get("/api/checkpoints").json()] == [CCDST]
    shutil.copytree(checkpoints_copy / CCDST, checkpoints_copy / "late-arrival")
    assert [c["id"] for c in client.get("/api/checkpoints").json()] == [CCDST, "late-arrival"]
    assert client.get("/api/checkpoints/late-arrival/front").status_code == 200
    shutil.rmtree(checkpoints_copy / "late-arrival")
    assert [c["id"] for c in client.get("/api/checkpoints").json()] == [CCDST]
    assert client.get("/api/checkpoints/late-arrival").status_code == 404


def test_replaced_checkpoint_is_reloaded(make_client: AppFactory, checkpoints_copy: Path) -> None:
    client = make_client(checkpoints_dir=checkpoints_copy)
    assert client.get(f"/api/checkpoints/{CCDST}").json()["status"] == "ok"
    weights = checkpoints_copy / CCDST / "model.safetensors"
    weights.write_bytes(weights.read_bytes()[:-1] + b"\x01")
    assert client.get(f"/api/checkpoints/{CCDST}").json()["status"] == "broken"


def test_missing_checkpoints_folder_lists_nothing(make_client: AppFactory, tmp_path: Path) -> None:
    client = make_client(checkpoints_dir=tmp_path / "does-not-exist")
    assert client.get("/api/checkpoints").json() == []


def test_non_finite_metrics_are_null(make_client: AppFactory, checkpoints_copy: Path) -> None:
    meta_path = checkpoints_copy / CCDST / "checkpoint.json"
    meta = json.loads(meta_path.read_text())
    meta["metrics"]["igd"] = float("nan")
    meta["config"]["learning_rate"] = float("inf")
    meta_path.write_text(json.dumps(meta))  # Python writes bare NaN/Infinity; the server must not
    client = make_client(checkpoints_dir=checkpoints_copy)
    listing = strict_json(client.get("/api/checkpoints").text)
    assert listing[0]["metrics"]["igd"] is None
    detail = strict_json(client.get(f"/api/checkpoints/{CCDST}").text)
    assert detail["config"]["learning_rate"] is None
