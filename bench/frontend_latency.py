"""Perceived latency of the Explore page: from a click on a front dot to the first streamed step
painted, and to the first video frame painted, in Debian's Chromium (Playwright) against a real
`pcn serve` started here on a free loopback port.

The page marks its own timeline: `pcn:click` at the pointer event's time, `pcn:start-sent` once
the start message is on the socket, `pcn:first-step-received` and `pcn:first-frame-received` as
the messages arrive, `pcn:first-step` and `pcn:first-frame` in a task right after the animation
frame that painted them. This script clicks dots and reads those marks; it prints each phase's
median over `--clicks` clicks per checkpoint against the targets of issue 18 (50 ms to the first
step, 100 ms to the first frame), and the load average, since on a shared machine the numbers move
with it.

`--compare DIR` serves a second copy of the project (for example `git archive <commit>` unpacked in
DIR) beside this one, and clicks the two pages in turn, so a before/after comparison shares one
machine load:

    .venv/bin/python bench/frontend_latency.py                      # ccdst-v0 and lunar-lander
    .venv/bin/python bench/frontend_latency.py --clicks 21 --ids ccdst-v0
    mkdir -p /tmp/before && git archive HEAD~3 | tar -x -C /tmp/before
    .venv/bin/python bench/frontend_latency.py --compare /tmp/before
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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = os.environ.get("PCN_E2E_CHROMIUM", "/usr/bin/chromium")
# The browser tests' flags (tests/e2e/conftest.py): headless, software WebGL for the plots.
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
TARGET_STEP_MS = 50.0
TARGET_FRAME_MS = 100.0
PHASES = {
    "sent": "pcn:start-sent",
    "step came": "pcn:first-step-received",
    "first step": "pcn:first-step",
    "frame came": "pcn:first-frame-received",
    "first frame": "pcn:first-frame",
}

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
(names) => {
  const at = (name) => performance.getEntriesByName(name, 'mark').at(-1)?.startTime ?? null;
  const click = at('pcn:click');
  return Object.fromEntries(names.map((name) => [name, click === null || at(name) === null ? null : at(name) - click]));
}
"""

PAINTED = "() => ['pcn:first-step', 'pcn:first-frame'].every((name) => performance.getEntriesByName(name).length)"
PLOT = "() => document.getElementById('front-plot') || document.getElementById('front-splom')"


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def start_server(source: Path, checkpoints: Path, port: int, store: Path) -> subprocess.Popen[bytes]:
    """`pcn serve` from the project at `source` (its own server and frontend), on `port`."""
    env = {**os.environ, "PYTHONPATH": str(source)}
    command = [sys.executable, "-m", "agent.cli", "serve", "--host", "127.0.0.1", "--port", str(port)]
    process = subprocess.Popen(
        [*command, "--checkpoints", str(checkpoints), "--store", str(store), "--no-viser"],
        cwd=source,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 90
    while True:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/health", timeout=2):
                return process
        except OSError:
            if time.monotonic() > deadline or process.poll() is not None:
                process.kill()
                raise RuntimeError(f"the server from {source} did not start") from None
            time.sleep(0.2)


@dataclass
class Target:
    """One served copy of the project and the page clicking it."""

    label: str
    source: Path
    port: int
    page: Any = None
    timings: dict[str, list[float]] = field(default_factory=dict)
    missed: int = 0


def open_checkpoint(page: Any, base: str, checkpoint: str) -> int:
    page.goto(f"{base}/?checkpoint={checkpoint}")
    page.wait_for_function("() => Number(document.getElementById('front-plots').dataset.frontPoints) > 0")
    page.wait_for_function("() => document.getElementById('server-status').dataset.kind === 'ok'")
    page.evaluate(f"() => ({PLOT})().scrollIntoView({{ block: 'center' }})")
    page.wait_for_timeout(500)
    return int(page.evaluate(POINT_POSITION, 0)["count"])


def click_once(page: Any, index: int, press_ms: int = 0) -> dict[str, float | None] | None:
    """Click front point `index` (hovering first: Plotly picks the point from the hover), wait for the
    first step and frame to be painted, stop the episode; the marks relative to the click, or None
    if no episode started (the click missed the dot three times) or its marks never came."""
    started = False
    for _attempt in range(3):
        page.evaluate("() => performance.clearMarks()")
        position = page.evaluate(POINT_POSITION, index)
        page.mouse.move(position["x"], position["y"])
        page.wait_for_timeout(150)
        if press_ms > 0:  # a person's click: the button is held for a moment, then released
            page.mouse.down()
            page.wait_for_timeout(press_ms)
            page.mouse.up()
        else:  # down and up at once: the page handles the press inside the click's latency
            page.mouse.click(position["x"], position["y"])
        try:  # a click can miss the dot under heavy load (the hover not yet picked up): try again
            page.wait_for_function("() => performance.getEntriesByName('pcn:start-sent').length", timeout=3000)
            started = True
            break
        except Exception:
            page.mouse.move(5, 5)
            page.wait_for_timeout(300)
    marks: dict[str, float | None] | None = None
    if started:
        try:
            page.wait_for_function(PAINTED, timeout=30_000)
            marks = page.evaluate(MARKS, list(PHASES.values()))
        except Exception:
            print(f"  point {index}: no first step and frame painted within 30 s", file=sys.stderr)
    else:
        print(f"  point {index}: three clicks started no episode", file=sys.stderr)
    page.evaluate("() => { const stop = document.getElementById('stop-button'); stop.disabled || stop.click(); }")
    page.wait_for_function("() => document.getElementById('stop-button').disabled", timeout=30_000)
    page.wait_for_timeout(300)
    return marks


def median(values: list[float]) -> str:
    return f"{statistics.median(values):.1f}" if values else "n/a"


def load_average() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f} {five:.2f} {fifteen:.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoints", type=Path, default=REPO / "checkpoints", help="checkpoints folder to serve")
    parser.add_argument("--ids", default="ccdst-v0,lunar-lander", help="comma-separated checkpoint ids to click on")
    parser.add_argument("--clicks", type=int, default=15, help="clicks per checkpoint (the median is reported)")
    parser.add_argument("--compare", type=Path, help="another copy of the project, clicked in turn with this one")
    parser.add_argument(
        "--press-ms",
        type=int,
        default=0,
        help="hold the button this long between press and release, as a person does (0: at once)",
    )
    args = parser.parse_args()

    from playwright.sync_api import sync_playwright

    targets = [Target("this", REPO, free_port())]
    if args.compare:
        targets.append(Target(f"{args.compare}", args.compare.resolve(), free_port()))
    checkpoints = args.checkpoints.resolve()
    print(f"load average at the start: {load_average()} ({os.cpu_count()} cores)")
    with tempfile.TemporaryDirectory() as tmp:
        stores = [Path(tmp) / f"store{k}.sqlite" for k in range(len(targets))]
        servers = [start_server(t.source, checkpoints, t.port, store) for t, store in zip(targets, stores, strict=True)]
        try:
            with sync_playwright() as playwright:
                browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                for target in targets:
                    target.page = browser.new_page(viewport={"width": 1400, "height": 900})
                for checkpoint in args.ids.split(","):
                    for target in targets:
                        target.timings, target.missed = {name: [] for name in PHASES}, 0
                        count = open_checkpoint(target.page, f"http://127.0.0.1:{target.port}", checkpoint)
                    for k in range(args.clicks):
                        for target in targets:  # in turn, so both see the same load
                            marks = click_once(target.page, k % count, args.press_ms)
                            if marks is None:
                                target.missed += 1
                                continue
                            for name, mark in PHASES.items():
                                if (value := marks[mark]) is not None:
                                    target.timings[name].append(value)
                    report(checkpoint, targets)
                browser.close()
        finally:
            for server in servers:
                server.terminate()
                server.wait(timeout=30)
    print(f"load average at the end: {load_average()}")
    print(f"targets: first step < {TARGET_STEP_MS:.0f} ms, first frame < {TARGET_FRAME_MS:.0f} ms (medians)")


def report(checkpoint: str, targets: list[Target]) -> None:
    header = "".join(f"{name:>12}" for name in PHASES)
    print(f"\n{checkpoint}: median ms from the click (load average {load_average()})")
    print(f"{'served from':<28}{header}   verdict")
    for target in targets:
        cells = "".join(f"{median(target.timings[name]):>12}" for name in PHASES)
        step, frame = target.timings["first step"], target.timings["first frame"]
        met = step and frame and statistics.median(step) < TARGET_STEP_MS and statistics.median(frame) < TARGET_FRAME_MS
        label = target.label if len(target.label) <= 27 else "..." + target.label[-24:]
        missed = f", {target.missed} missed" if target.missed else ""
        print(f"{label:<28}{cells}   {'met' if met else 'over target'} ({len(step)} clicks{missed})")


if __name__ == "__main__":
    main()
