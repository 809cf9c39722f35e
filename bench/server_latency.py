"""Latency and throughput of the explorer server's rollout websocket (a benchmark, not a test).

Measures, against a running `pcn serve` (--url) or one it starts on a free port (--spawn):

1. time from a `start` message to the first `step` message: median and 95th percentile over N
   rollouts on one open connection (target: median under 50 ms);
2. time to stream a whole long episode (the longest front episode of the served lunar lander
   checkpoints if there are any, else of any served checkpoint), without and with frames, as a ratio to the same
   rollout (fresh environment included) run directly in Python with `agent.rollout.rollout`
   (target: at most 1.5 without frames);
3. 16 concurrent websocket clients streaming that episode, all of which must end with the return
   the direct rollout achieves (target: no failures). A client told "busy" retries after a pause.

The direct rollouts load the same checkpoint folders (--checkpoints) with torch on one thread, as
the server runs them.

    .venv/bin/python bench/server_latency.py --spawn
    .venv/bin/python bench/server_latency.py --url http://127.0.0.1:8000 --checkpoints checkpoints
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import torch
from websockets.asyncio.client import ClientConnection, connect

from agent.checkpoint import load_checkpoint
from agent.rollout import rollout

REPO = Path(__file__).resolve().parent.parent
LANDER = "lunar-lander"
logger = logging.getLogger("bench.server_latency")


@dataclass(frozen=True)
class Command:
    checkpoint: str
    desired_return: list[float]
    desired_horizon: int
    seed: int = 0

    def start(self, **options: Any) -> str:
        return json.dumps(
            {
                "type": "start",
                "checkpoint": self.checkpoint,
                "desired_return": self.desired_return,
                "desired_horizon": self.desired_horizon,
                "seed": self.seed,
                **options,
            }
        )


@dataclass(frozen=True)
class Streamed:
    seconds: float
    first_step_seconds: float
    steps: int
    frames: int
    frame_bytes: int
    achieved_return: list[float]
    busy_retries: int = 0


# --------------------------------------------------------------------------- the server
def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@contextmanager
def spawned_server(checkpoints: Path, max_rollouts: int) -> Iterator[str]:
    """`pcn serve` on a free loopback port with a throw-away run store; yields its URL."""
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        command = [
            sys.executable,
            "-m",
            "agent.cli",
            "serve",
            "--port",
            str(port),
            "--checkpoints",
            str(checkpoints),
            "--store",
            str(Path(tmp) / "store.sqlite"),
            "--max-rollouts",
            str(max_rollouts),
        ]
        server = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        url = f"http://127.0.0.1:{port}"
        try:
            wait_until_up(url, server)
            yield url
        finally:
            server.terminate()
            server.wait(timeout=30)


def wait_until_up(url: str, server: subprocess.Popen[bytes], timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if server.poll() is not None:
            raise SystemExit(f"the server exited: {server.stderr.read().decode() if server.stderr else ''}")
        try:
            if httpx.get(f"{url}/api/health", timeout=1.0).status_code == 200:
                return
        except httpx.HTTPError:
            time.sleep(0.2)
    raise SystemExit(f"the server at {url} did not come up within {timeout:.0f} s")


def ws_url(url: str) -> str:
    return url.replace("http://", "ws://", 1).replace("https://", "wss://", 1) + "/ws/rollout"


def choose_commands(url: str) -> tuple[Command, Command]:
    """(a short command for latency, the longest-episode command for streaming), from the served fronts."""
    checkpoints = [c for c in httpx.get(f"{url}/api/checkpoints").json() if c["status"] == "ok"]
    if not checkpoints:
        raise SystemExit(f"{url} serves no loadable checkpoint")
    fronts = {c["id"]: httpx.get(f"{url}/api/checkpoints/{c['id']}/front").json() for c in checkpoints}

    def command(checkpoint_id: str, longest: bool) -> Command:
        points = sorted(fronts[checkpoint_id]["points"], key=lambda p: p["length"] or 0)
        point = points[-1] if longest else points[0]
        return Command(checkpoint_id, point["desired_return"], int(point["desired_horizon"]))

    def longest(checkpoint: dict[str, Any]) -> float:
        return max(p["length"] or 0 for p in fronts[checkpoint["id"]]["points"])

    shortest_env = min(checkpoints, key=longest)
    landers = [c for c in checkpoints if LANDER in (c["env_id"] or "")]
    episode = max(landers or checkpoints, key=longest)  # the lander with the longest episode, if any
    return command(shortest_env["id"], longest=False), command(episode["id"], longest=True)


# --------------------------------------------------------------------------- websocket clients
async def receive(ws: ClientConnection) -> dict[str, Any]:
    return json.loads(await ws.recv())


async def open_socket(url: str) -> ClientConnection:
    ws = await connect(ws_url(url), max_size=None)
    hello = await receive(ws)
    assert hello["type"] == "hello", hello
    return ws


async def stream(ws: ClientConnection, command: Command, frames: bool = False) -> Streamed:
    """Run one rollout on an open connection, retrying while the server is busy."""
    retries = 0
    while True:
        started = time.perf_counter()
        await ws.send(command.start(frames=frames))
        first_step = None
        steps = frame_count = frame_bytes = 0
        while True:
            message = await receive(ws)
            kind = message["type"]
            if kind == "steps":
                steps += len(message["steps"])
                first_step = first_step or time.perf_counter() - started
            elif kind == "frame":
                frame_count += 1
                frame_bytes += len(message["data"]) * 3 // 4
            elif kind == "done":
                return Streamed(
                    time.perf_counter() - started,
                    first_step or 0.0,
                    steps,
                    frame_count,
                    frame_bytes,
                    message["achieved_return"],
                    retries,
                )
            elif kind == "error" and message["code"] == "busy":
                retries += 1
                await asyncio.sleep(0.05)
                break
            elif kind == "error":
                raise RuntimeError(f"server error: {message}")


async def first_step_latencies(url: str, command: Command, count: int) -> list[float]:
    ws = await open_socket(url)
    try:
        await stream(ws, command)  # warm-up: loads the checkpoint into the server's cache
        return [(await stream(ws, command)).first_step_seconds for _ in range(count)]
    finally:
        await ws.close()


async def stream_once(url: str, command: Command, frames: bool, repeats: int) -> list[Streamed]:
    ws = await open_socket(url)
    try:
        await stream(ws, command, frames)
        return [await stream(ws, command, frames) for _ in range(repeats)]
    finally:
        await ws.close()


async def concurrent_clients(url: str, command: Command, clients: int) -> list[Streamed | BaseException]:
    async def client() -> Streamed:
        ws = await open_socket(url)
        try:
            return await stream(ws, command)
        finally:
            await ws.close()

    return await asyncio.gather(*(client() for _ in range(clients)), return_exceptions=True)


# --------------------------------------------------------------------------- the same rollout in Python
class DirectRollout:
    """The streamed rollout run in-process, fresh environment included, as the server runs it."""

    def __init__(self, folder: Path, command: Command) -> None:
        self.checkpoint = load_checkpoint(folder)
        self.command = command
        self.achieved_return: list[float] = []
        self.length = 0
        self.run(render=False)  # warm-up: imports, Box2D, pygame
        self.run(render=True)

    def run(self, render: bool) -> float:
        started = time.perf_counter()
        env = self.checkpoint.make_env(render_mode="rgb_array" if render else None)
        command = self.command
        for record in rollout(
            self.checkpoint.policy,
            env,
            np.array(command.desired_return),
            command.desired_horizon,
            seed=command.seed,
            render=render,
        ):
            self.achieved_return, self.length = [float(x) for x in record.accrued_return], record.t + 1
        env.close()
        return time.perf_counter() - started


async def paired_runs(
    url: str, direct: DirectRollout, frames: bool, repeats: int
) -> tuple[list[Streamed], list[float]]:
    """Streamed and direct runs interleaved, so load from other processes hits both alike."""
    ws = await open_socket(url)
    try:
        await stream(ws, direct.command, frames)
        streamed, direct_seconds = [], []
        for _ in range(repeats):
            streamed.append(await stream(ws, direct.command, frames))
            direct_seconds.append(direct.run(render=frames))
        return streamed, direct_seconds
    finally:
        await ws.close()


# --------------------------------------------------------------------------- report
def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.array(values), q))


def ms(seconds: float) -> str:
    return f"{seconds * 1000:.1f} ms"


def report_latency(latencies: list[float], command: Command) -> bool:
    median, p95 = statistics.median(latencies), percentile(latencies, 95)
    ok = median < 0.050
    print(
        f"start -> first step ({command.checkpoint}, {len(latencies)} rollouts): median {ms(median)}, "
        f"p95 {ms(p95)}, max {ms(max(latencies))}  [target median < 50 ms: {'ok' if ok else 'MISSED'}]"
    )
    return ok


def report_streaming(label: str, streamed: list[Streamed], direct_runs: list[float], target: float | None) -> bool:
    seconds, direct_seconds = statistics.median(s.seconds for s in streamed), statistics.median(direct_runs)
    ratio = seconds / direct_seconds
    steps = streamed[0].steps
    extra = ""
    if streamed[0].frames:
        extra = f", {streamed[0].frames} frames, {streamed[0].frame_bytes / streamed[0].frames / 1024:.1f} KiB each"
    verdict = "" if target is None else f"  [target <= {target}: {'ok' if ratio <= target else 'MISSED'}]"
    print(
        f"{label}: {steps} steps in {ms(seconds)} ({seconds / steps * 1e6:.0f} us/step{extra}); "
        f"direct {ms(direct_seconds)}; ratio {ratio:.2f}{verdict}"
    )
    return target is None or ratio <= target


def report_concurrency(results: list[Streamed | BaseException], expected: list[float], seconds: float) -> bool:
    failures = [r for r in results if isinstance(r, BaseException)]
    wrong = [r for r in results if isinstance(r, Streamed) and not np.allclose(r.achieved_return, expected, atol=1e-6)]
    retries = sum(r.busy_retries for r in results if isinstance(r, Streamed))
    ok = not failures and not wrong
    print(
        f"{len(results)} concurrent clients: {len(results) - len(failures) - len(wrong)} completed with the right "
        f"return in {seconds:.2f} s, {len(failures)} failed, {len(wrong)} wrong, {retries} busy retries  "
        f"[target no failures: {'ok' if ok else 'MISSED'}]"
    )
    for failure in failures[:3]:
        print(f"  failure: {failure!r}")
    return ok


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000", help="server to measure")
    parser.add_argument("--spawn", action="store_true", help="start `pcn serve` on a free port instead")
    parser.add_argument(
        "--checkpoints",
        type=Path,
        default=REPO / "checkpoints",
        help="the folder the server serves (for the direct rollouts, and for --spawn)",
    )
    parser.add_argument("--rollouts", type=int, default=100, help="rollouts for the first-step latency")
    parser.add_argument("--repeats", type=int, default=9, help="repetitions of each whole-episode measurement")
    parser.add_argument("--clients", type=int, default=16, help="concurrent websocket clients")
    parser.add_argument(
        "--episode",
        metavar="ID:R1,R2,...:HORIZON",
        help="the long-episode command instead of the longest front point, e.g. lunar-lander:0,100,-20,-10:700",
    )
    return parser.parse_args()


def parse_command(text: str) -> Command:
    checkpoint, desired_return, horizon = text.split(":")
    return Command(checkpoint, [float(x) for x in desired_return.split(",")], int(horizon))


async def measure(url: str, checkpoints: Path, args: argparse.Namespace) -> bool:
    short, episode = choose_commands(url)
    if args.episode:
        episode = parse_command(args.episode)
    print(
        f"server {url}; latency command on {short.checkpoint}, episodes on {episode.checkpoint} "
        f"(desired return {np.round(episode.desired_return, 2).tolist()}, horizon {episode.desired_horizon})"
    )
    ok = report_latency(await first_step_latencies(url, short, args.rollouts), short)
    direct = DirectRollout(checkpoints / episode.checkpoint, episode)
    if direct.length != 1000:
        print(
            f"note: this episode is {direct.length} steps long (a 1000-step figure needs a checkpoint whose "
            "front holds a 1000-step episode, e.g. a hovering lander)"
        )
    plain, direct_plain = await paired_runs(url, direct, frames=False, repeats=args.repeats)
    assert np.allclose(plain[0].achieved_return, direct.achieved_return, atol=1e-6)
    ok &= report_streaming("stream without frames", plain, direct_plain, target=1.5)
    with_frames, direct_render = await paired_runs(url, direct, frames=True, repeats=max(1, args.repeats // 3))
    report_streaming(
        "stream with frames (JPEG every step; direct renders every step)", with_frames, direct_render, target=None
    )
    expected = direct.achieved_return
    started = time.perf_counter()
    results = await concurrent_clients(url, episode, args.clients)
    ok &= report_concurrency(results, expected, time.perf_counter() - started)
    return ok


def main() -> int:
    logging.basicConfig(level=logging.WARNING)
    args = parse_args()
    torch.set_num_threads(1)  # as the server runs its rollouts
    if args.spawn:
        with spawned_server(args.checkpoints, max_rollouts=args.clients) as url:
            ok = asyncio.run(measure(url, args.checkpoints, args))
    else:
        ok = asyncio.run(measure(args.url, args.checkpoints, args))
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
