"""Issue 16's load probes, as numbers (a benchmark, not a test; loopback only, bounded in time).

1. Peak RSS and time of loading a hostile checkpoint (a copy of a bundled one whose checkpoint.json
   declares obs_dim 100,000 and hidden_dim 8,192: a 3.5 GB model), in a fresh interpreter, with
   this checkout's loader and, given --old-loader REF, with agent/checkpoint.py as of git REF.
2. Seconds until a server's four rollout slots are free again after four websocket clients each
   started a long rollout with frames (the bundled lander-landings 1,000-step front command at JPEG
   quality 95, about 11 MB of messages) and then never read (`--send-timeout`, default 1 s).
3. Seconds until a rollout paced at the slowest fps allowed (1) ends, truncated by the wall-clock
   limit (`--max-rollout-seconds`, default 2 s).
4. Seconds to load a small checkpoint while another checkpoint's load is held for 5 s (the loader
   of the held one blocks on an event, as a slow disk would): one lock for all loads made this the
   full 5 s.

    .venv/bin/python bench/security_probes.py
    .venv/bin/python bench/security_probes.py --old-loader fa30978^   # the loader before issue 16
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
CHECKPOINTS = REPO / "checkpoints"
sys.path.insert(0, str(REPO))


_VERSION_1_MODEL = ("obs_dim", "action_dim", "reward_dim", "hidden_dim", "continuous", "tanh_output")


def hostile_copy(folder: Path, version_1: bool = False) -> Path:
    """The bundled CCDST checkpoint declaring a 3.5 GB model (as format version 1 for old loaders)."""
    target = folder / ("hostile-v1" if version_1 else "hostile")
    shutil.copytree(CHECKPOINTS / "ccdst-v0", target)
    meta_path = target / "checkpoint.json"
    meta = json.loads(meta_path.read_text())
    if version_1:
        meta["format_version"] = 1
        meta["model"] = {key: meta["model"][key] for key in _VERSION_1_MODEL}
    meta["model"].update(obs_dim=100_000, hidden_dim=8192)
    meta["spaces"]["observation"]["shape"] = [100_000]
    meta_path.write_text(json.dumps(meta))
    return target


def load_rss(folder: Path, loader_source: str | None) -> tuple[float, float, str]:
    """(peak RSS in MB, seconds, outcome) of loading `folder` in a fresh interpreter."""
    prelude = "from agent.checkpoint import load_checkpoint\n"
    if loader_source is not None:
        prelude = textwrap.dedent(f"""
            import importlib.util, sys
            spec = importlib.util.spec_from_file_location("old_checkpoint", {loader_source!r})
            module = importlib.util.module_from_spec(spec)
            sys.modules["old_checkpoint"] = module  # pydantic resolves the models' module
            spec.loader.exec_module(module)
            load_checkpoint = module.load_checkpoint
        """)
    code = prelude + textwrap.dedent(f"""
        import resource, sys, time
        import torch  # imported before the clock starts, as in a running server
        started = time.perf_counter()
        try:
            load_checkpoint({str(folder)!r})
            outcome = "loaded"
        except Exception as exc:
            outcome = f"{{type(exc).__name__}}: {{str(exc)[-90:]}}"
        elapsed = time.perf_counter() - started
        sys.stdout.write(f"{{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}} {{elapsed}} {{outcome}}\\n")
    """)
    result = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    rss_kb, seconds, outcome = result.stdout.strip().split(" ", 2)
    return int(rss_kb) / 1024, float(seconds), outcome


def baseline_rss() -> float:
    code = "import resource, sys, torch, agent.checkpoint\n"
    code += "sys.stdout.write(str(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss))"
    return int(subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True).stdout) / 1024


# ----------------------------------------------------------------------------- a live server
def serve(store: Path, **overrides: Any) -> tuple[str, Any, threading.Thread]:
    import uvicorn

    from server.app import create_app
    from server.settings import Settings

    settings = Settings(checkpoints_dir=CHECKPOINTS, store_path=store, baselines_dir=None, **overrides)
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    server = uvicorn.Server(uvicorn.Config(create_app(settings), log_level="warning", ws_per_message_deflate=False))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [listener]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 60
    while not server.started:
        if time.monotonic() > deadline:
            raise RuntimeError("the server did not start")
        time.sleep(0.02)
    return f"127.0.0.1:{listener.getsockname()[1]}", server, thread


def active_rollouts(address: str) -> int:
    import httpx

    return int(httpx.get(f"http://{address}/api/health", timeout=10).json()["rollouts"]["active"])


def non_reading_client(address: str, start: dict[str, Any]) -> socket.socket:
    host, port = address.split(":")
    client = socket.socket()
    client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    client.connect((host, int(port)))
    key = base64.b64encode(os.urandom(16)).decode()
    client.sendall(
        f"GET /ws/rollout HTTP/1.1\r\nHost: {address}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n".encode()
    )
    response = b""
    while b"\r\n\r\n" not in response:
        response += client.recv(1024)
    payload, mask = json.dumps(start).encode(), os.urandom(4)
    size = bytes([0x80 | len(payload)]) if len(payload) < 126 else bytes([0x80 | 126]) + len(payload).to_bytes(2, "big")
    client.sendall(bytes([0x81]) + size + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))
    return client


LONG_EPISODE_CHECKPOINT = "lunar-lander-landings"  # the bundled checkpoint with a 1,000-step front episode


def long_start(seed: int) -> dict[str, Any]:
    points = json.loads((CHECKPOINTS / LONG_EPISODE_CHECKPOINT / "front.json").read_text())["points"]
    point = max(points, key=lambda p: p["length"])
    return {
        "type": "start",
        "checkpoint": LONG_EPISODE_CHECKPOINT,
        "desired_return": point["desired_return"],
        "desired_horizon": int(point["desired_horizon"]),
        "frames": True,
        "seed": seed,
    }


def slots_freed(address: str, limit: float) -> tuple[float, int]:
    """(seconds until no rollout is active after four non-reading clients started, most seen at once)."""
    clients = [non_reading_client(address, long_start(seed)) for seed in range(4)]
    started, most = time.monotonic(), 0
    try:
        while True:
            active = active_rollouts(address)
            most = max(most, active)
            if most and not active:
                return time.monotonic() - started, most
            if time.monotonic() - started > limit:
                return float("inf"), most
            time.sleep(0.05)
    finally:
        for client in clients:
            client.close()


def slow_pace_seconds(address: str) -> tuple[float, str]:
    from websockets.sync.client import connect

    with connect(f"ws://{address}/ws/rollout", open_timeout=10) as ws:
        ws.recv()
        started = time.monotonic()
        start = long_start(0) | {"frames": False, "fps": 1}
        ws.send(json.dumps(start))
        while (message := json.loads(ws.recv(timeout=60)))["type"] != "done":
            pass
        return time.monotonic() - started, str(message["reason"])


def concurrent_load_seconds(folder: Path) -> float:
    import server.registry as registry_module
    from server.registry import CheckpointRegistry

    shutil.copytree(CHECKPOINTS / "ccdst-v0", folder / "slow")
    shutil.copytree(CHECKPOINTS / "ccdst-v0", folder / "fast")
    release = threading.Event()
    real = registry_module.load_checkpoint

    def held(path: Any) -> Any:
        if Path(path).name == "slow":
            release.wait(5)
        return real(path)

    registry_module.load_checkpoint = held  # type: ignore[assignment]
    try:
        registry = CheckpointRegistry(folder)
        slow = threading.Thread(target=registry.load, args=("slow",))
        slow.start()
        time.sleep(0.2)
        started = time.monotonic()
        registry.load("fast")
        seconds = time.monotonic() - started
        release.set()
        slow.join()
    finally:
        registry_module.load_checkpoint = real
    return seconds


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--old-loader", metavar="REF", help="also load the hostile checkpoint with the loader of REF")
    parser.add_argument("--send-timeout", type=float, default=1.0)
    parser.add_argument("--max-rollout-seconds", type=float, default=2.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        hostile = hostile_copy(folder)
        print(f"baseline (python, torch, agent.checkpoint imported): {baseline_rss():.0f} MB peak RSS")
        rss, seconds, outcome = load_rss(hostile, None)
        print(f"hostile checkpoint, this loader: {rss:.0f} MB peak RSS, {seconds:.2f} s -> {outcome}")
        if args.old_loader:
            old = folder / "old_checkpoint.py"
            source = subprocess.run(
                ["git", "show", f"{args.old_loader}:agent/checkpoint.py"], cwd=REPO, capture_output=True, text=True
            )
            old.write_text(source.stdout)
            rss, seconds, outcome = load_rss(hostile_copy(folder, version_1=True), str(old))
            print(
                f"hostile checkpoint, loader of {args.old_loader}: {rss:.0f} MB peak RSS, {seconds:.2f} s -> {outcome}"
            )

        seconds = concurrent_load_seconds(folder / "registry")
        print(f"loading a small checkpoint while another's load is held 5 s: {seconds:.2f} s")

        address, server, thread = serve(
            folder / "store.sqlite",
            jpeg_quality=95,
            send_timeout_seconds=args.send_timeout,
            max_rollout_seconds=args.max_rollout_seconds,
        )
        try:
            seconds, most = slots_freed(address, limit=60)
            print(
                f"4 clients that never read (send timeout {args.send_timeout:g} s): {most} slots held, "
                f"all free after {seconds:.2f} s"
            )
            seconds, reason = slow_pace_seconds(address)
            print(
                f"a rollout paced at fps 1 (limit {args.max_rollout_seconds:g} s): "
                f"ended '{reason}' after {seconds:.2f} s"
            )
        finally:
            server.should_exit = True
            thread.join(30)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
