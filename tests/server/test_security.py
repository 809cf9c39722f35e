"""Issue 16's probes of the server, kept as tests: a hostile checkpoints folder, slow clients,
leaked secrets, cross-site requests and dead trainers."""

from __future__ import annotations

import json
import shutil
import threading
import time
from pathlib import Path

import pytest
from server_helpers import CCDST, AppFactory, strict_json

from server.registry import CheckpointRegistry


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

    def load(folder: Path):  # type: ignore[no-untyped-def]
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
