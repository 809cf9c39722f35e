"""Perceived latency of the Explore page: from a click on a front dot to the first streamed step
painted, and to the first video frame shown, in Debian's Chromium (Playwright) against a real
`pcn serve` started here on a free loopback port.

The page marks its own timeline (performance marks `pcn:click` at the pointer event's time,
`pcn:start-sent`, `pcn:first-step` in the animation frame that paints it, `pcn:first-frame` once the
image is decoded); this script clicks dots and reads those marks. Medians over `--clicks` clicks
per checkpoint are printed against the targets of issue 18 (50 ms to the first step, 100 ms to the
first frame).

    .venv/bin/python bench/frontend_latency.py                      # ccdst-v0 and lunar-lander
    .venv/bin/python bench/frontend_latency.py --checkpoints checkpoints --clicks 21 --ids ccdst-v0
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = os.environ.get("PCN_E2E_CHROMIUM", "/usr/bin/chromium")
TARGET_STEP_MS = 50.0
TARGET_FRAME_MS = 100.0

# Where front point `index` is drawn: the 2-D plot, or the first scatter-matrix panel.
POINT_POSITION = """
(index) => {
  const gd = document.getElementById('front-plot') || document.getElementById('front-splom');
  const trace = gd._fullData.find((t) => t.meta === 'front');
  const layout = gd._fullLayout;
  const splom = trace.type === 'splom';
  const x = splom ? trace.dimensions[0].values[index] : trace.x[index];
  const y = splom ? trace.dimensions[1].values[index] : trace.y[index];
  const xa = layout.xaxis, ya = splom ? layout.yaxis2 : layout.yaxis;
  const box = gd.getBoundingClientRect();
  const count = trace._length ?? trace.x?.length;
  return { x: box.left + xa._offset + xa.l2p(x), y: box.top + ya._offset + ya.l2p(y), count };
}
"""

MARKS = """
() => {
  const at = (name) => performance.getEntriesByName(name, 'mark').at(-1)?.startTime ?? null;
  return {
    click: at('pcn:click'), sent: at('pcn:start-sent'), received: at('pcn:first-step-received'),
    step: at('pcn:first-step'), frame: at('pcn:first-frame'),
  };
}
"""


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def start_server(checkpoints: Path, port: int, store: Path) -> subprocess.Popen[bytes]:
    pcn = Path(sys.executable).with_name("pcn")
    command = [str(pcn)] if pcn.is_file() else [sys.executable, "-m", "agent.cli"]
    store_args = ["--store", str(store), "--no-viser"]
    process = subprocess.Popen(
        [*command, "serve", "--host", "127.0.0.1", "--port", str(port), "--checkpoints", str(checkpoints), *store_args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 60
    while True:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/health", timeout=2):
                return process
        except OSError:
            if time.monotonic() > deadline or process.poll() is not None:
                process.kill()
                raise RuntimeError("the server did not start") from None
            time.sleep(0.2)


def measure(page: Any, base: str, checkpoint: str, clicks: int) -> dict[str, list[float]]:
    page.goto(f"{base}/?checkpoint={checkpoint}")
    page.wait_for_function("() => Number(document.getElementById('front-plots').dataset.frontPoints) > 0")
    page.wait_for_function("() => document.getElementById('server-status').dataset.kind === 'ok'")
    page.wait_for_timeout(500)
    timings: dict[str, list[float]] = {"sent": [], "received": [], "step": [], "frame": []}
    count = int(page.evaluate(POINT_POSITION, 0)["count"])
    for k in range(clicks):
        position = page.evaluate(POINT_POSITION, k % count)
        page.mouse.move(position["x"], position["y"])
        page.wait_for_timeout(150)  # Plotly picks the clicked point from the hover
        page.mouse.click(position["x"], position["y"])
        page.wait_for_function(
            "() => ['pcn:first-step', 'pcn:first-frame'].every((name) => performance.getEntriesByName(name).length)",
            timeout=30_000,
        )
        marks = page.evaluate(MARKS)
        for name in timings:
            if marks[name] is not None and marks["click"] is not None:
                timings[name].append(marks[name] - marks["click"])
        page.evaluate("() => { const stop = document.getElementById('stop-button'); stop.disabled || stop.click(); }")
        page.wait_for_function("() => document.getElementById('stop-button').disabled", timeout=30_000)
        page.wait_for_timeout(200)
    return timings


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoints", type=Path, default=REPO / "checkpoints", help="checkpoints folder to serve")
    parser.add_argument("--ids", default="ccdst-v0,lunar-lander", help="comma-separated checkpoint ids to click on")
    parser.add_argument("--clicks", type=int, default=15, help="clicks per checkpoint (the median is reported)")
    args = parser.parse_args()

    from playwright.sync_api import sync_playwright

    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        server = start_server(args.checkpoints, port, Path(tmp) / "store.sqlite")
        try:
            with sync_playwright() as playwright:
                flags = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
                browser = playwright.chromium.launch(executable_path=CHROMIUM, args=flags)
                page = browser.new_page(viewport={"width": 1400, "height": 900})
                print(
                    f"{'checkpoint':<16} {'start sent':>11} {'step came':>10} {'first step':>11} {'first frame':>12}"
                    "   (median ms from the click)"
                )
                for checkpoint in args.ids.split(","):
                    timings = measure(page, f"http://127.0.0.1:{port}", checkpoint, args.clicks)
                    sent, came, step, frame = (
                        statistics.median(timings[name]) for name in ("sent", "received", "step", "frame")
                    )
                    verdict = "ok" if step < TARGET_STEP_MS and frame < TARGET_FRAME_MS else "over target"
                    print(
                        f"{checkpoint:<16} {sent:>11.1f} {came:>10.1f} {step:>11.1f} {frame:>12.1f}"
                        f"   {verdict} ({len(timings['step'])} clicks)"
                    )
                print(f"targets: first step < {TARGET_STEP_MS:.0f} ms, first frame < {TARGET_FRAME_MS:.0f} ms")
                browser.close()
        finally:
            server.terminate()
            server.wait(timeout=30)


if __name__ == "__main__":
    main()
