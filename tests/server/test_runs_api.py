"""Training runs: listing, metrics and fronts from the run store; live events; start and stop."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from server_helpers import AppFactory, strict_json

import server.events
from agent.store import RunStore

DONE, LIVE = "done-run", "live-run"


@pytest.fixture(scope="module")
def store_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A store with a finished run (metrics, an infinite value, fronts) and a running one; shared
    by the module's tests, so they only read it."""
    tmp_path = tmp_path_factory.mktemp("store")
    path = tmp_path / "runs" / "store.sqlite"
    store = RunStore(path)
    store.create_run("ccdst-v0", {"total_timesteps": 600, "seed": 1, "learning_rate": float("nan")}, run_id=DONE)
    for step in (100, 200, 300, 400):
        store.log_metrics(DONE, step, {"train/loss": 1.0 / step, "train/steps_per_second": 50.0})
    store.log_metrics(DONE, 400, {"eval/igd": float("inf"), "eval/hypervolume": 20.5})
    store.log_front(DONE, 200, [{"desired_return": [-1.0, 1.0], "achieved_return": [-1.0, float("nan")]}])
    store.log_front(DONE, 400, [{"desired_return": [-2.0, 3.0], "achieved_return": [-2.0, 2.9]}])
    store.finish_run(DONE, "finished", checkpoint=str(tmp_path / "elsewhere" / "ccdst"))
    store.create_run("mo-mountaincarcontinuous-deterministic-v0", {"total_timesteps": 9000}, run_id=LIVE)
    return path


@pytest.fixture
def runs_client(make_client: AppFactory, store_path: Path) -> TestClient:
    return make_client(store_path=store_path)


def parse_events(text: str) -> list[dict[str, Any]]:
    """A text/event-stream body as a list of {event, id, data, retry} (comments dropped)."""
    events = []
    for block in text.replace("\r\n", "\n").split("\n\n"):
        fields: dict[str, Any] = {}
        for line in block.split("\n"):
            if line and not line.startswith(":"):
                name, _, value = line.partition(":")
                fields[name] = value[1:] if value.startswith(" ") else value
        if "data" in fields:
            fields["data"] = strict_json(fields["data"])
            events.append(fields)
    return events


def metric_ids(events: list[dict[str, Any]]) -> list[int]:
    return [row["id"] for e in events if e["event"] == "metrics" for row in e["data"]["metrics"]]


def front_ids(events: list[dict[str, Any]]) -> list[int]:
    return [e["data"]["id"] for e in events if e["event"] == "front"]


def test_lists_runs_newest_first(runs_client: TestClient) -> None:
    runs = strict_json(runs_client.get("/api/runs").text)
    assert [r["id"] for r in runs] == [LIVE, DONE]
    done = runs[1]
    assert (done["status"], done["steps"], done["seed"], done["managed"]) == ("finished", 600, 1, False)
    assert done["checkpoint_id"] is None  # not in this server's checkpoints folder: no id, and no path
    assert "elsewhere" not in runs_client.get("/api/runs").text
    assert runs[0]["status"] == "running" and runs[0]["finished"] is None


def test_run_detail_has_config_and_latest_metrics(runs_client: TestClient) -> None:
    detail = strict_json(runs_client.get(f"/api/runs/{DONE}").text)
    assert detail["config"]["learning_rate"] is None  # NaN in the store, null on the wire
    assert detail["latest"]["train/loss"]["value"] == pytest.approx(1.0 / 400)
    assert detail["latest"]["eval/igd"]["value"] is None
    assert detail["latest"]["eval/hypervolume"]["step"] == 400


def test_metrics_page_in_row_order(runs_client: TestClient) -> None:
    first = strict_json(runs_client.get(f"/api/runs/{DONE}/metrics", params={"limit": 3}).text)
    assert [m["name"] for m in first["metrics"]] == ["train/loss", "train/steps_per_second", "train/loss"]
    rest = runs_client.get(f"/api/runs/{DONE}/metrics", params={"after": first["next_after"]}).json()
    ids = [m["id"] for m in first["metrics"] + rest["metrics"]]
    assert len(ids) == 10 and ids == sorted(set(ids))
    assert runs_client.get(f"/api/runs/{DONE}/metrics", params={"after": rest["next_after"]}).json()["metrics"] == []


def test_run_fronts(runs_client: TestClient) -> None:
    fronts = strict_json(runs_client.get(f"/api/runs/{DONE}/fronts").text)
    assert [f["step"] for f in fronts["fronts"]] == [200, 400]
    assert fronts["fronts"][0]["points"][0]["achieved_return"] == [-1.0, None]
    newer = runs_client.get(f"/api/runs/{DONE}/fronts", params={"after": fronts["fronts"][0]["id"]}).json()
    assert [f["step"] for f in newer["fronts"]] == [400]


@pytest.mark.parametrize(
    ("method", "path"),
    [
        ("get", "/api/runs/nope"),
        ("get", "/api/runs/nope/metrics"),
        ("get", "/api/runs/nope/fronts"),
        ("get", "/api/runs/nope/events"),
        ("post", "/api/runs/nope/stop"),
    ],
)
def test_unknown_run_is_404(runs_client: TestClient, method: str, path: str) -> None:
    response = runs_client.request(method, path)
    assert response.status_code == 404 and "'nope'" in response.json()["detail"]


@pytest.mark.parametrize("params", [{"after": -1}, {"limit": 0}, {"limit": 100_000}, {"after": "x"}])
def test_bad_paging_is_422(runs_client: TestClient, params: dict[str, Any]) -> None:
    assert runs_client.get(f"/api/runs/{DONE}/metrics", params=params).status_code == 422


def test_events_of_a_finished_run(runs_client: TestClient) -> None:
    response = runs_client.get(f"/api/runs/{DONE}/events")
    assert response.status_code == 200 and response.headers["content-type"].startswith("text/event-stream")
    assert "content-encoding" not in response.headers  # compressing would hold events back in buffers
    events = parse_events(response.text)
    assert events[0]["event"] == "status" and events[0]["retry"] == "2000"
    assert [e["event"] for e in events] == ["status", "metrics", "front", "front", "end"]
    assert len(metric_ids(events)) == 10 and len(front_ids(events)) == 2
    assert events[-1]["data"]["status"] == "finished"
    assert events[-1]["id"] == f"m{metric_ids(events)[-1]}-f{front_ids(events)[-1]}"
    infinite = [row for row in events[1]["data"]["metrics"] if row["name"] == "eval/igd"]
    assert infinite[0]["value"] is None


def test_resume_with_last_event_id_has_no_duplicates(runs_client: TestClient, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(server.events, "BATCH_ROWS", 3)  # several metrics events to resume between
    everything = parse_events(runs_client.get(f"/api/runs/{DONE}/events").text)
    assert sum(e["event"] == "metrics" for e in everything) == 4
    all_metrics, all_fronts = metric_ids(everything), front_ids(everything)
    for cut in range(1, len(everything)):
        seen = everything[:cut]
        resumed = parse_events(
            runs_client.get(f"/api/runs/{DONE}/events", headers={"Last-Event-ID": seen[-1]["id"]}).text
        )
        assert metric_ids(seen) + metric_ids(resumed) == all_metrics, cut
        assert front_ids(seen) + front_ids(resumed) == all_fronts, cut
        assert resumed[-1]["event"] == "end"
    by_query = parse_events(runs_client.get(f"/api/runs/{DONE}/events", params={"cursor": everything[2]["id"]}).text)
    assert metric_ids(everything[:3]) + metric_ids(by_query) == all_metrics


@pytest.mark.parametrize("bad", ["42", "m1", "m-1-f0", "f1-m2", "m1-f2-x"])
def test_malformed_last_event_id_is_400(runs_client: TestClient, bad: str) -> None:
    response = runs_client.get(f"/api/runs/{DONE}/events", headers={"Last-Event-ID": bad})
    assert response.status_code == 400 and "m<metric id>-f<front id>" in response.json()["detail"]


def test_live_events_follow_the_run_to_its_end(make_client: AppFactory, tmp_path: Path) -> None:
    store = RunStore(tmp_path / "store.sqlite")
    store.create_run("ccdst-v0", {"total_timesteps": 500}, run_id=LIVE)
    client = make_client(store_path=store.path)

    def train() -> None:
        for step in range(1, 6):
            time.sleep(0.05)
            store.log_metrics(LIVE, step * 100, {"train/loss": 1.0 / step})
        store.log_front(LIVE, 500, [{"desired_return": [-5.0, -5.0]}])
        store.finish_run(LIVE, "stopped")

    trainer = threading.Thread(target=train)
    trainer.start()
    events = parse_events(client.get(f"/api/runs/{LIVE}/events").text)
    trainer.join()
    assert next(e["data"]["status"] for e in events if e["event"] == "status") == "running"
    assert events[-1]["event"] == "end" and events[-1]["data"]["status"] == "stopped"
    assert len(metric_ids(events)) == 5 == len(set(metric_ids(events)))
    assert len(front_ids(events)) == 1


def test_no_store_yet_means_no_runs(make_client: AppFactory, tmp_path: Path) -> None:
    client = make_client(store_path=tmp_path / "nothing" / "store.sqlite")
    assert client.get("/api/runs").json() == []
    assert client.get("/api/runs/x").status_code == 404
    assert not (tmp_path / "nothing").exists()  # reading never creates a store


def test_unreadable_store_is_503(make_client: AppFactory, tmp_path: Path) -> None:
    broken = tmp_path / "store.sqlite"
    broken.write_bytes(b"this is not sqlite" * 100)
    client = make_client(store_path=broken)
    response = client.get("/api/runs")
    assert response.status_code == 503 and "cannot be read" in response.json()["detail"]


def test_presets(runs_client: TestClient) -> None:
    presets = {p["env"]: p for p in runs_client.get("/api/presets").json()}
    assert {"ccdst-v0", "mo-lunar-lander-continuous-deterministic-v0"} <= set(presets)
    assert presets["ccdst-v0"]["steps"] == presets["ccdst-v0"]["config"]["total_timesteps"]


@pytest.mark.parametrize(
    ("body", "fragment"),
    [
        ({"env": "CartPole-v1", "steps": 100}, "no preset for 'CartPole-v1'"),
        ({"env": "ccdst-v0", "steps": 0}, "greater than or equal to 1"),
        ({"env": "ccdst-v0", "steps": 2_000_000}, "maximum of 1000000"),
        ({"env": "ccdst-v0", "steps": 100, "seed": -5}, "seed"),
        ({"env": "ccdst-v0"}, "steps: Field required"),
        ({"env": "ccdst-v0", "steps": 100, "out": "/etc"}, "out"),
    ],
)
def test_bad_run_requests_are_422(
    make_client: AppFactory, store_path: Path, body: dict[str, Any], fragment: str
) -> None:
    client = make_client(store_path=store_path, max_training_steps=1_000_000)
    response = client.post("/api/runs", json=body)
    assert response.status_code == 422 and fragment in response.json()["detail"]


def test_starting_runs_needs_the_token(make_client: AppFactory, store_path: Path) -> None:
    client = make_client(store_path=store_path, token="s3cret", max_training_runs=0)
    assert client.post("/api/runs", json={"env": "ccdst-v0", "steps": 10}).status_code == 401
    assert client.post(f"/api/runs/{LIVE}/stop").status_code == 401
    response = client.post(
        "/api/runs", json={"env": "ccdst-v0", "steps": 10}, headers={"Authorization": "Bearer s3cret"}
    )
    assert response.status_code == 429  # authorised, but this server may not launch runs at all


def test_runs_it_did_not_start_cannot_be_stopped(runs_client: TestClient) -> None:
    response = runs_client.post(f"/api/runs/{LIVE}/stop")
    assert response.status_code == 409 and "not started by this server" in response.json()["detail"]


def _wait_for(client: TestClient, run_id: str, done: Any, timeout: float = 90.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        run = client.get(f"/api/runs/{run_id}").json()
        if done(run):
            return run
        time.sleep(0.1)
    raise AssertionError(f"run {run_id} did not get there in {timeout} s: {run}")


@pytest.mark.slow
def test_started_run_trains_into_store_and_checkpoints(make_client: AppFactory, tmp_path: Path) -> None:
    checkpoints, store_path = tmp_path / "ck", tmp_path / "runs" / "store.sqlite"
    client = make_client(checkpoints_dir=checkpoints, store_path=store_path, max_training_runs=1)
    response = client.post("/api/runs", json={"env": "ccdst-v0", "steps": 200, "seed": 3})
    assert response.status_code == 202, response.text
    run = response.json()
    assert run["status"] in ("starting", "running") and run["managed"] and run["env"] == "ccdst-v0"
    assert run["id"] in [r["id"] for r in client.get("/api/runs").json()]
    busy = client.post("/api/runs", json={"env": "ccdst-v0", "steps": 200})
    assert busy.status_code == 429 and "at most 1" in busy.json()["detail"]

    events = parse_events(client.get(f"/api/runs/{run['id']}/events").text)  # follows it to the end
    assert events[-1]["event"] == "end" and events[-1]["data"]["status"] == "finished"
    assert any(
        row["name"] == "eval/hypervolume" for e in events if e["event"] == "metrics" for row in e["data"]["metrics"]
    )
    finished = client.get(f"/api/runs/{run['id']}").json()
    assert finished["checkpoint_id"] == run["id"] and not finished["managed"]
    record = RunStore(store_path).get_run(run["id"])
    assert record is not None and record.status == "finished" and record.config["seed"] == 3
    listing = {c["id"]: c for c in client.get("/api/checkpoints").json()}
    assert listing[run["id"]]["status"] == "ok" and listing[run["id"]]["seed"] == 3
    assert (tmp_path / "runs" / "logs" / f"{run['id']}.log").is_file()

    while client.get("/api/health").json()["training_runs"]["active"]:  # the finished trainer exits
        time.sleep(0.05)
    long_run = client.post("/api/runs", json={"env": "ccdst-v0", "steps": 5_000_000}).json()
    _wait_for(client, long_run["id"], lambda r: r["latest"])  # training (and its SIGTERM handler) is up
    stopping = client.post(f"/api/runs/{long_run['id']}/stop")
    assert stopping.status_code == 202 and stopping.json()["stop_requested"]
    stopped = _wait_for(client, long_run["id"], lambda r: r["status"] != "running")
    assert stopped["status"] == "stopped" and stopped["checkpoint_id"] == long_run["id"]
    assert client.get(f"/api/checkpoints/{long_run['id']}").json()["status"] == "ok"
    again = client.post(f"/api/runs/{long_run['id']}/stop")
    assert again.status_code == 409 and "already ended" in again.json()["detail"]


def test_the_stated_run_budget_limit_is_the_one_enforced(runs_client: TestClient) -> None:
    from server.schemas import StartRunRequest

    limit = runs_client.get("/api/limits").json()["max_run_steps"]
    assert StartRunRequest(env="ccdst-v0", steps=limit).steps == limit
    with pytest.raises(ValueError, match="less than or equal to"):
        StartRunRequest(env="ccdst-v0", steps=limit + 1)
    refused = runs_client.post("/api/runs", json={"env": "ccdst-v0", "steps": limit + 1})
    assert refused.status_code == 422
