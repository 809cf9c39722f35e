"""How long a command-to-outcome map takes (a benchmark, not a test). Target: a 20 x 20 map on
ccdst-v0 complete in under 2 s.

Serves the bundled checkpoints with the real app (uvicorn on a free port, torch on one thread as
`pcn serve` runs it) and times POST /api/checkpoints/<id>/outcome-map from the request to its
`map_done` line over HTTP, each run with a new seed so the cache never answers (CCDST does not
depend on the seed, so every run does the same work); then once more with a repeated seed (the
cache), and the same grid rolled out in-process with agent.outcome_map.roll_out_grid. Prints the
median of --runs runs after one warm-up (which loads the checkpoint).

    .venv/bin/python bench/outcome_map.py
    .venv/bin/python bench/outcome_map.py --checkpoint lunar-lander --size 10 --runs 3
"""

from __future__ import annotations

import argparse
import json
import logging
import socket
import statistics
import sys
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _serve(checkpoints: Path) -> tuple[str, Any]:
    import uvicorn

    from server.app import create_app
    from server.settings import Settings

    port = _free_port()
    settings = Settings(port=port, checkpoints_dir=checkpoints, frontend_dir=ROOT / "frontend", viser_port=None)
    server = uvicorn.Server(uvicorn.Config(create_app(settings), host="127.0.0.1", port=port, log_level="warning"))
    threading.Thread(target=server.run, daemon=True).start()
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            httpx.get(url + "/api/health", timeout=2)
            return url, server
        except httpx.TransportError:
            time.sleep(0.1)
    raise RuntimeError("the server did not start")


def time_map(client: httpx.Client, url: str, checkpoint: str, size: int, seed: int) -> tuple[float, dict[str, Any]]:
    """Seconds from sending the request to the `map_done` line, and that line."""
    body = {"columns": size, "rows": size, "seed": seed}
    started = time.perf_counter()
    with client.stream("POST", f"{url}/api/checkpoints/{checkpoint}/outcome-map", json=body) as response:
        response.raise_for_status()
        cells = 0
        for line in response.iter_lines():
            message = json.loads(line)
            if message["type"] == "map_cells":
                cells = message["finished"]
            elif message["type"] == "map_done":
                elapsed = time.perf_counter() - started
                if cells != size * size:
                    raise RuntimeError(f"{cells} of {size * size} cells arrived")
                return elapsed, message
            elif message["type"] == "map_error":
                raise RuntimeError(message["message"])
    raise RuntimeError("the stream ended without map_done")


def in_process(checkpoints: Path, checkpoint: str, size: int, runs: int) -> float:
    """Median seconds of the same grid rolled out directly (environments made included)."""
    from agent.checkpoint import load_checkpoint
    from server.outcome_maps import GridRequest, resolve_grid

    loaded = load_checkpoint(checkpoints / checkpoint)
    request = GridRequest(0, 1, size, size, None, None, 0, None, None)
    grid = resolve_grid(loaded, request, max_cells=size * size, max_horizon=10_000)
    from agent.outcome_map import roll_out_grid

    times = []
    for _ in range(runs + 1):
        started = time.perf_counter()
        cells = list(roll_out_grid(loaded.policy, loaded.make_env, grid, seed=0, max_steps=5000))
        times.append(time.perf_counter() - started)
        assert len(cells) == grid.cells
    return statistics.median(times[1:])


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoints", type=Path, default=ROOT / "checkpoints")
    parser.add_argument("--checkpoint", default="ccdst-v0")
    parser.add_argument("--size", type=int, default=20, help="columns and rows")
    parser.add_argument("--runs", type=int, default=7)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    torch.set_num_threads(1)
    url, server = _serve(args.checkpoints)
    try:
        with httpx.Client(timeout=600) as client:
            time_map(client, url, args.checkpoint, args.size, seed=10_000)  # warm-up: loads the checkpoint
            times = [time_map(client, url, args.checkpoint, args.size, seed)[0] for seed in range(args.runs)]
            cached, done = time_map(client, url, args.checkpoint, args.size, seed=0)
            assert done["cached"], done
    finally:
        server.should_exit = True
    direct = in_process(args.checkpoints, args.checkpoint, args.size, args.runs)
    cells = args.size * args.size
    print(f"{args.checkpoint}: {args.size} x {args.size} map ({cells} episodes) over HTTP")
    print(f"  median {statistics.median(times):.3f} s of {args.runs} runs (min {min(times):.3f}, max {max(times):.3f})")
    print(f"  cached: {cached * 1000:.1f} ms; in-process roll_out_grid: median {direct:.3f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
