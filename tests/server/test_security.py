"""Issue 16's probes of the server, kept as tests: a hostile checkpoints folder, slow clients,
leaked secrets, cross-site requests and dead trainers."""

from __future__ import annotations

import base64
import json
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from server_helpers import CCDST, LANDER, AppFactory, Trained, strict_json

from agent.store import RunStore
from server.app import create_app
from server.registry import CheckpointRegistry
from server.settings import Settings


def _edit_meta(folder: Path, **env: object) -> None:
    path = folder / "checkpoint.json"
    meta = json.loads(path.read_text())
    meta["env"].update(env)
    path.write_text(json.dumps(meta))


# ----------------------------------------------------------------------------- checkpoints folder
def test_a_symlink_loop_is_one_broken_entry(make_client: AppFactory, checkpoints_copy: Path) -> None:
    """Item 2: ELOOP from one entry used to empty the whole listing."""
    (checkpoints_copy / "loop").symlink_to("loop")
    (checkpoints_copy / "ping").symlink_to("pong")
    (checkpoints_copy / "pong").symlink_to("ping")
    client = make_client(checkpoints_dir=checkpoints_copy)
    listing = {item["id"]: item for item in strict_json(client.get("/api/checkpoints").text)}
    assert set(listing) == {CCDST, "loop", "ping", "pong"}
    assert listing[CCDST]["status"] == "ok"
    for name in ("loop", "ping", "pong"):
        assert listing[name]["status"] == "broken"
        assert "Too many levels of symbolic links" in listing[name]["error"]
        assert str(checkpoints_copy) not in listing[name]["error"]
    detail = client.get("/api/checkpoints/loop")
    assert detail.status_code == 200 and detail.json()["status"] == "broken"
    assert client.get("/api/checkpoints/loop/front").status_code == 409
    rollout = client.post("/api/checkpoints/loop/rollouts", json={"desired_return": [0, 1], "desired_horizon": 2})
    assert rollout.status_code == 409


def test_a_checkpoint_naming_a_module_is_listed_broken_and_never_runs(
    make_client: AppFactory, checkpoints_copy: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    """Item 1: `this:Nothing-v0` printed the Zen of Python on a rollout and listed as ok."""
    hostile = checkpoints_copy / "zen"
    shutil.copytree(checkpoints_copy / CCDST, hostile)
    _edit_meta(hostile, id="this:Nothing-v0")
    client = make_client(checkpoints_dir=checkpoints_copy)
    listing = {item["id"]: item for item in client.get("/api/checkpoints").json()}
    assert listing["zen"]["status"] == "broken"
    assert "field 'env.id'" in listing["zen"]["error"] and "names a module" in listing["zen"]["error"]
    rollout = client.post("/api/checkpoints/zen/rollouts", json={"desired_return": [0, 1], "desired_horizon": 2})
    assert rollout.status_code == 409
    with client.websocket_connect("/ws/rollout") as ws:
        ws.receive_json()  # hello
        ws.send_json({"type": "start", "checkpoint": "zen", "desired_return": [0, 1], "desired_horizon": 2})
        error = ws.receive_json()
    assert error["type"] == "error" and error["code"] == "broken_checkpoint"
    assert "Beautiful is better than ugly" not in capfd.readouterr().out


def test_loading_one_checkpoint_does_not_stall_another(checkpoints_copy: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Item 4: loads ran one at a time under one lock, so a slow checkpoint stalled every other."""
    import server.registry as registry_module

    shutil.copytree(checkpoints_copy / CCDST, checkpoints_copy / "slow")
    release = threading.Event()
    real_load = registry_module.load_checkpoint

    def load(folder: Path):
        if Path(folder).name == "slow":
            assert release.wait(30)
        return real_load(folder)

    monkeypatch.setattr(registry_module, "load_checkpoint", load)
    registry = CheckpointRegistry(checkpoints_copy)
    slow = threading.Thread(target=registry.load, args=("slow",))
    slow.start()
    try:
        time.sleep(0.2)  # the slow load holds its lock now
        started = time.monotonic()
        assert registry.load(CCDST).env_id == "ccdst-v0"
        assert time.monotonic() - started < 10
        assert slow.is_alive()
    finally:
        release.set()
        slow.join(30)
    assert registry.load("slow").env_id == "ccdst-v0"


def test_the_event_loops_cache_lookup_never_returns_a_stale_or_unloaded_checkpoint(checkpoints_copy: Path) -> None:
    """`cached` lets a websocket start skip the worker thread; it must answer None whenever `load`
    would read something: never loaded, files changed since, gone, or an id that names no folder."""
    registry = CheckpointRegistry(checkpoints_copy)
    assert registry.cached(CCDST) is None  # not loaded yet
    loaded = registry.load(CCDST)
    assert registry.cached(CCDST) is loaded
    front = checkpoints_copy / CCDST / "front.json"
    front.write_text(front.read_text() + "\n")  # the files changed: load again, which re-reads
    assert registry.cached(CCDST) is None
    reloaded = registry.load(CCDST)
    assert reloaded is not loaded and registry.cached(CCDST) is reloaded
    shutil.rmtree(checkpoints_copy / CCDST)
    assert registry.cached(CCDST) is None
    for hostile in ("../" + LANDER, "", "a/b", "x" * 200):
        assert registry.cached(hostile) is None


def test_the_listing_restores_a_checkpoint_whose_save_was_cut_short(
    make_client: AppFactory, checkpoints_copy: Path
) -> None:
    """Item 5: a save killed between its two renames left only a hidden `.X.old-...` copy."""
    dead_pid = 2**22 + 12345  # above the default pid_max: no such process
    (checkpoints_copy / CCDST).rename(checkpoints_copy / f".{CCDST}.old-{dead_pid}-0123abcd")
    (checkpoints_copy / f".{CCDST}.tmp-{dead_pid}-89abcdef").mkdir()
    client = make_client(checkpoints_dir=checkpoints_copy)
    listing = client.get("/api/checkpoints").json()
    assert [(item["id"], item["status"]) for item in listing] == [(CCDST, "ok")]
    assert sorted(p.name for p in checkpoints_copy.iterdir()) == [CCDST]


# ----------------------------------------------------------------------------- a live server


LiveServer = Callable[..., str]
"""live_server(**settings overrides) -> "127.0.0.1:<port>" of a uvicorn server in a thread."""


@pytest.fixture
def live_server(trained: Trained, tmp_path: Path) -> Iterator[LiveServer]:
    import uvicorn

    running: list[tuple[Any, threading.Thread]] = []

    def start(**overrides: Any) -> str:
        values: dict[str, Any] = {
            "checkpoints_dir": trained.checkpoints_dir,
            "store_path": trained.store_path,
            "frontend_dir": tmp_path / "no-frontend",
            "baselines_dir": None,
            **overrides,
        }
        settings = Settings(**values)
        listener = socket.socket()
        listener.bind(("127.0.0.1", 0))
        # log_config None: uvicorn's loggers propagate to the root, where caplog sees them
        config = uvicorn.Config(create_app(settings), log_config=None, ws_per_message_deflate=False)
        server = uvicorn.Server(config)
        thread = threading.Thread(target=server.run, kwargs={"sockets": [listener]}, daemon=True)
        thread.start()
        deadline = time.monotonic() + 30
        while not server.started:
            assert time.monotonic() < deadline and thread.is_alive(), "the server did not start"
            time.sleep(0.02)
        running.append((server, thread))
        return f"127.0.0.1:{listener.getsockname()[1]}"

    yield start
    for server, thread in running:
        server.should_exit = True
        thread.join(30)


def _frame(text: str) -> bytes:
    """One masked client text frame."""
    payload, mask = text.encode(), os.urandom(4)
    length = len(payload)
    size = bytes([0x80 | length]) if length < 126 else bytes([0x80 | 126]) + length.to_bytes(2, "big")
    header = bytes([0x81]) + size
    return header + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload))


def non_reading_client(address: str, start: dict[str, Any], path: str = "/ws/rollout") -> socket.socket:
    """A websocket client that sends `start` and then never reads (a tiny receive buffer, so the
    server's sends back up at once)."""
    host, port = address.split(":")
    client = socket.socket()
    client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    client.connect((host, int(port)))
    key = base64.b64encode(os.urandom(16)).decode()
    client.sendall(
        f"GET {path} HTTP/1.1\r\nHost: {address}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n".encode()
    )
    response = b""
    while b"\r\n\r\n" not in response:
        response += client.recv(1024)
    assert response.startswith(b"HTTP/1.1 101"), response
    client.sendall(_frame(json.dumps(start)))
    return client


def _start_message(checkpoint: str = LANDER, **options: Any) -> dict[str, Any]:
    desired = [0.0, 0.0] if checkpoint == CCDST else [0.0, -100.0, -10.0, -10.0]
    return {"type": "start", "checkpoint": checkpoint, "desired_return": desired, "desired_horizon": 1000, **options}


def _health(address: str) -> dict[str, Any]:
    import httpx

    return httpx.get(f"http://{address}/api/health", timeout=10).json()


REPO = Path(__file__).resolve().parents[2]
LONG_EPISODE_CHECKPOINT = "lunar-lander-landings"
"""The bundled checkpoint with the longest front episode (a 1,000-step lander policy)."""


def _long_frames_start(seed: int) -> dict[str, Any]:
    """The bundled lander's longest front command, with frames: 1,000 steps and megabytes of
    messages at JPEG quality 95, more than the socket buffers hold."""
    points = json.loads((REPO / "checkpoints" / LONG_EPISODE_CHECKPOINT / "front.json").read_text())["points"]
    point = max(points, key=lambda p: p["length"])
    return {
        "type": "start",
        "checkpoint": LONG_EPISODE_CHECKPOINT,
        "desired_return": point["desired_return"],
        "desired_horizon": int(point["desired_horizon"]),
        "frames": True,
        "seed": seed,
    }


def test_clients_that_never_read_lose_their_slots(live_server: LiveServer) -> None:
    """Item 3: four websockets that started a rollout and never read held every slot forever.
    Each is dropped once a send has waited send_timeout_seconds, and its slot freed."""
    address = live_server(
        checkpoints_dir=REPO / "checkpoints", jpeg_quality=95, max_concurrent_rollouts=4, send_timeout_seconds=1.0
    )
    clients = [non_reading_client(address, _long_frames_start(seed)) for seed in range(4)]
    try:
        started = time.monotonic()
        busy_seen = False
        while (active := _health(address)["rollouts"]["active"]) or not busy_seen:
            busy_seen = busy_seen or active == 4
            assert time.monotonic() - started < 30, f"{active} slots still held after 30 s"
            time.sleep(0.05)
        assert busy_seen  # they did hold every slot for a while
    finally:
        for client in clients:
            client.close()


def _ws(address: str, token: str | None = None, origin: str | None = None) -> Any:
    from websockets.sync.client import connect

    path = f"ws://{address}/ws/rollout" + (f"?token={token}" if token else "")
    return connect(path, origin=origin, open_timeout=10)  # type: ignore[arg-type]


def test_a_slowly_paced_rollout_is_truncated_by_the_wall_clock_limit(make_client: AppFactory) -> None:
    """Item 3: `fps` as low as allowed still frees its slot after max_rollout_seconds."""
    client = make_client(max_rollout_seconds=1.0)
    with client.websocket_connect("/ws/rollout") as ws:
        assert ws.receive_json()["type"] == "hello"
        started = time.monotonic()
        ws.send_json(_start_message(fps=1))
        while (message := ws.receive_json())["type"] != "done":
            assert message["type"] == "steps", message
        elapsed = time.monotonic() - started
    assert message["reason"] == "truncated" and message["length"] <= 3
    assert 0.9 < elapsed < 5
    assert client.get("/api/health").json()["rollouts"]["active"] == 0


@pytest.mark.parametrize("fps", [0.001, 1e-300, 0.5])
def test_paces_below_one_step_a_second_are_refused(make_client: AppFactory, fps: float) -> None:
    """Items 3 and 9: fps 0.001 was valid (a slot held for 1,000 s a step); 1e-300 passed
    validation and then failed the rollout with an OverflowError."""
    client = make_client()
    with client.websocket_connect("/ws/rollout") as ws:
        assert ws.receive_json()["type"] == "hello"
        ws.send_json(_start_message(CCDST, fps=fps))
        error = ws.receive_json()
        assert error["type"] == "error" and error["code"] == "invalid_message", error
        assert "fps" in error["message"]
        ws.send_json(_start_message(CCDST, frames=True, frame_fps=1e-300))
        error = ws.receive_json()
        assert error["code"] == "invalid_message" and "frame_fps" in error["message"]
        ws.send_json(_start_message(CCDST, fps=1000))  # the connection is still usable
        while ws.receive_json()["type"] != "done":
            pass
    assert client.get("/api/health").json()["rollouts"]["active"] == 0


# ----------------------------------------------------------------------------- secrets and origins
class _Collect(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(record.getMessage())


def test_the_token_never_reaches_the_log(live_server: LiveServer) -> None:
    """Item 7: uvicorn logged `/ws/rollout?token=...` for every websocket."""
    import httpx

    token = "s3cret-token-value"
    address = live_server(token=token)
    # A handler on uvicorn's own loggers (what a log file gets), not caplog: an earlier test's
    # uvicorn may have configured them not to propagate.
    collect = _Collect()
    loggers = [logging.getLogger(name) for name in ("uvicorn.access", "uvicorn.error")]
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.addHandler(collect)
        logger.setLevel(logging.INFO)
    try:
        with _ws(address, token=token) as ws:
            assert json.loads(ws.recv())["type"] == "hello"
        with _ws(address, token="wrong-" + token) as ws:
            assert json.loads(ws.recv())["code"] == "unauthorized"
        httpx.get(f"http://{address}/api/health?token={token}", timeout=10)
        time.sleep(0.2)
    finally:
        for logger, level in zip(loggers, levels, strict=True):
            logger.removeHandler(collect)
            logger.setLevel(level)
    lines = collect.lines
    assert any("WebSocket /ws/rollout?token=[redacted]" in line for line in lines), lines
    assert any("/api/health?token=[redacted]" in line for line in lines), lines
    assert not any(token in line for line in lines), lines


def test_the_origin_must_match_the_port(make_client: AppFactory, live_server: LiveServer) -> None:
    """Item 8: `Origin: http://127.0.0.1:9999` was accepted on POST and on the websocket."""
    import httpx

    client = make_client()
    body = {"desired_return": [0, 1], "desired_horizon": 2}
    url = f"/api/checkpoints/{CCDST}/rollouts"
    assert client.post(url, json=body, headers={"Origin": "http://testserver:9999"}).status_code == 403
    assert client.post(url, json=body, headers={"Origin": "https://testserver"}).status_code == 403
    assert client.post(url, json=body, headers={"Origin": "http://testserver"}).status_code == 200
    with client.websocket_connect("/ws/rollout", headers={"Origin": "http://testserver:9999"}) as ws:
        assert ws.receive_json()["code"] == "unauthorized"

    address = live_server()
    port = address.split(":")[1]
    other = "http://127.0.0.1:9999" if port != "9999" else "http://127.0.0.1:9998"
    post = httpx.post(f"http://{address}{url}", json=body, headers={"Origin": other}, timeout=30)
    assert post.status_code == 403
    same = httpx.post(f"http://{address}{url}", json=body, headers={"Origin": f"http://{address}"}, timeout=30)
    assert same.status_code == 200
    with _ws(address, origin=other) as ws:
        assert json.loads(ws.recv())["code"] == "unauthorized"
    with _ws(address, origin=f"http://{address}") as ws:
        assert json.loads(ws.recv())["type"] == "hello"


# ----------------------------------------------------------------------------- runs


def _events(text: str) -> list[tuple[str, dict[str, Any]]]:
    events = []
    for block in text.replace("\r\n", "\n").split("\n\n"):
        fields = dict(line.split(": ", 1) for line in block.split("\n") if ": " in line and not line.startswith(":"))
        if "event" in fields and "data" in fields:
            events.append((fields["event"], json.loads(fields["data"])))
    return events


def _wait(predicate: Callable[[], Any], timeout: float, what: str) -> Any:
    deadline = time.monotonic() + timeout
    while not (value := predicate()):
        assert time.monotonic() < deadline, what
        time.sleep(0.1)
    return value


def test_a_trainer_killed_with_sigkill_leaves_a_lost_run(make_client: AppFactory, tmp_path: Path) -> None:
    """Item 11: `pcn train` killed with -9 left its run "running" forever: its event stream never
    ended and stop answered 409."""
    store_path = tmp_path / "runs" / "store.sqlite"
    command = [sys.executable, "-m", "agent.cli", "train", "--env", "ccdst-v0", "--steps", "10000000"]
    command += ["--store", str(store_path), "--run-id", "doomed", "--out", str(tmp_path / "out"), "--no-progress"]
    trainer = subprocess.Popen(command, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait(lambda: store_path.exists() and RunStore(store_path).get_run("doomed"), 120, "the run never started")
        client = make_client(store_path=store_path)
        assert client.get("/api/runs/doomed").json()["status"] == "running"  # alive: left alone
    finally:
        trainer.send_signal(signal.SIGKILL)
        trainer.wait(30)
    run = client.get("/api/runs/doomed").json()
    assert run["status"] == "lost" and f"process {trainer.pid}" in run["error"]
    assert RunStore(store_path).get_run("doomed").status == "lost"  # type: ignore[union-attr]
    events = _events(client.get("/api/runs/doomed/events").text)  # ends instead of tailing forever
    assert events[-1][0] == "end" and events[-1][1]["status"] == "lost"
    stop = client.post("/api/runs/doomed/stop")
    assert stop.status_code == 409 and "(lost)" in stop.json()["detail"]
    assert [r["status"] for r in client.get("/api/runs").json()] == ["lost"]


def test_a_run_whose_writer_lives_stays_running(make_client: AppFactory, tmp_path: Path) -> None:
    store_path = tmp_path / "store.sqlite"
    writer = subprocess.Popen(
        [
            sys.executable,
            "-c",
            f"from agent.store import RunStore; RunStore({str(store_path)!r}).create_run("
            "'ccdst-v0', {}, run_id='alive'); print('ok', flush=True); import time; time.sleep(60)",
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert writer.stdout is not None and writer.stdout.readline().strip() == "ok"
        client = make_client(store_path=store_path)
        assert client.get("/api/runs/alive").json()["status"] == "running"
        # A reused process id is not the writer: the recorded start time tells them apart.
        with RunStore(store_path)._connect() as conn:
            conn.execute("UPDATE runs SET writer_start = '1' WHERE id = 'alive'")
        assert client.get("/api/runs/alive").json()["status"] == "lost"
    finally:
        writer.kill()
        writer.wait(30)


def test_a_failed_runs_error_names_no_server_path(make_client: AppFactory, tmp_path: Path) -> None:
    """Item 12: the launcher's error quoted the trainer's log, which names the absolute store path."""
    checkpoints, store_path = tmp_path / "ck", tmp_path / "secret-place" / "store.sqlite"
    client = make_client(checkpoints_dir=checkpoints, store_path=store_path, max_training_runs=1)
    run_id = client.post("/api/runs", json={"env": "ccdst-v0", "steps": 10_000_000}).json()["id"]
    _wait(lambda: client.get(f"/api/runs/{run_id}").json()["latest"], 120, "the run never trained")
    launcher = client.app.state.services.launcher  # type: ignore[attr-defined]
    launcher.get(run_id).process.send_signal(signal.SIGKILL)
    run = _wait(
        lambda: (r := client.get(f"/api/runs/{run_id}").json())["status"] != "running" and r, 30, "never reaped"
    )
    assert run["status"] == "failed" and "trainer exited with code -9" in run["error"]
    assert "store.sqlite" in run["error"]  # the log line is quoted ...
    assert str(tmp_path) not in run["error"] and "secret-place" not in run["error"]  # ... without its folder
    for listed in client.get("/api/runs").json():
        assert str(tmp_path) not in (listed["error"] or "")


def test_a_rest_rollout_whose_environment_cannot_be_built_is_409(
    make_client: AppFactory, checkpoints_copy: Path
) -> None:
    """Item 6: the REST rollout answered 500 where the websocket said rollout_failed."""
    odd = checkpoints_copy / "odd-kwargs"
    shutil.copytree(checkpoints_copy / CCDST, odd)
    _edit_meta(odd, kwargs={"no_such_option": 1})  # plain data, but the environment refuses it
    client = make_client(checkpoints_dir=checkpoints_copy)
    response = client.post(
        "/api/checkpoints/odd-kwargs/rollouts", json={"desired_return": [0, 1], "desired_horizon": 2}
    )
    assert response.status_code == 409, response.text
    detail = response.json()["detail"]
    assert detail.startswith("the rollout failed: CheckpointError: odd-kwargs/checkpoint.json: field 'env'")
    assert "TypeError" in detail and str(checkpoints_copy) not in detail
    with client.websocket_connect("/ws/rollout") as ws:
        ws.receive_json()
        ws.send_json({"type": "start", "checkpoint": "odd-kwargs", "desired_return": [0, 1], "desired_horizon": 2})
        error = ws.receive_json()
    assert error["code"] == "rollout_failed" and "TypeError" in error["message"]
    assert str(checkpoints_copy) not in error["message"]
    assert client.get("/api/health").json()["rollouts"]["active"] == 0


def test_a_store_written_before_writers_were_recorded_still_reads(make_client: AppFactory, tmp_path: Path) -> None:
    """Old stores gain the writer columns; their running runs have no writer to check and stay."""
    import sqlite3

    from agent.store import SCHEMA

    path = tmp_path / "old.sqlite"
    old_schema = SCHEMA.replace(",\n    writer_pid INTEGER,\n    writer_host TEXT,\n    writer_start TEXT", "")
    assert "writer_pid" not in old_schema
    with sqlite3.connect(path) as conn:
        conn.executescript(old_schema)
        conn.execute(
            "INSERT INTO runs (id, env, config, status, started) VALUES ('old', 'ccdst-v0', '{}', 'running', 1)"
        )
    client = make_client(store_path=path)
    assert client.get("/api/runs/old").json()["status"] == "running"  # read-only: no columns needed
    store = RunStore(path)  # a writer opening it adds them
    assert store.get_run("old").writer_pid is None  # type: ignore[union-attr]
    store.create_run("ccdst-v0", {}, run_id="new")
    assert store.get_run("new").writer_pid == os.getpid()  # type: ignore[union-attr]
    assert [r["status"] for r in client.get("/api/runs").json()] == ["running", "running"]
