"""Side by side: trade-offs played on one clock. The final returns are run_episode's for the same
commands and seeds, a scrubbed step shows the rollout generator's record of that step in every
lane, the link brings the same view back, and the page fits a phone without scrolling sideways."""

from __future__ import annotations

import contextlib
import json
import shutil
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlencode, urlsplit

import numpy as np
import pytest
from e2e_helpers import CCDST, Server, save_screenshot
from playwright.sync_api import TimeoutError as PlaywrightTimeoutError

from agent.checkpoint import Checkpoint, load_checkpoint
from agent.evaluation import run_episode
from agent.rollout import rollout

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[2]
BUNDLED_LANDER = "lunar-lander"


def trade_off(desired: list[float], horizon: int, seed: int) -> str:
    return f"{','.join(str(v) for v in desired)}:{horizon}:{seed}"


def parsed(text: str) -> tuple[list[float], int, int]:
    """A trade-off of the link as numbers (JavaScript writes -6 where Python writes -6.0)."""
    returns, horizon, seed = text.split(":")
    return [float(v) for v in returns.split(",")], int(horizon), int(seed)


def records(checkpoint: Checkpoint, desired: list[float], horizon: int, seed: int) -> list[Any]:
    env = checkpoint.make_env()
    try:
        return list(rollout(checkpoint.policy, env, np.array(desired, dtype=np.float32), horizon, seed=seed))
    finally:
        env.close()


def wait_until_played(page: Any, lanes: int | None = None) -> list[dict[str, Any]]:
    """Every lane's final return once all are played (`lanes` of them, or however many the page chose)."""
    page.wait_for_function(
        "(n) => { const all = document.querySelectorAll('.sbs-lane').length;"
        " return all >= 2 && (n === null || all === n)"
        " && document.querySelectorAll('.sbs-lane[data-achieved]').length === all"
        " && !document.getElementById('sbs-scrub').disabled; }",
        arg=lanes,
        timeout=60_000,
    )
    return [
        {
            "achieved": json.loads(node.get_attribute("data-achieved")),
            "length": int(node.get_attribute("data-length")),
            "seed": int(node.get_attribute("data-seed")),
        }
        for node in page.locator(".sbs-lane").all()
    ]


def scoreboard(page: Any, lane: int, objectives: int) -> list[float]:
    cell = "#sbs-scoreboard td[data-lane='{}'][data-objective='{}']"
    return [float(page.locator(cell.format(lane, k)).get_attribute("data-value")) for k in range(objectives)]


def scrub_to(page: Any, step: int) -> None:
    page.evaluate(
        """(t) => { const s = document.getElementById('sbs-scrub'); s.value = String(t);
                    s.dispatchEvent(new Event('input', {bubbles: true})); }""",
        step,
    )


def test_two_ccdst_trade_offs_end_where_run_episode_does_and_the_link_returns(page: Any, server: Server) -> None:
    checkpoint = load_checkpoint(server.checkpoints_dir / CCDST)
    points = checkpoint.front.points
    chosen = [(points[0].desired_return, round(points[0].desired_horizon), 0)]
    chosen.append((points[-1].desired_return, round(points[-1].desired_horizon), 3))
    query = urlencode([("checkpoint", CCDST)] + [("t", trade_off(*c)) for c in chosen])
    page.goto(f"/side_by_side.html?{query}")
    lanes = wait_until_played(page, 2)
    for lane, (desired, horizon, seed) in zip(lanes, chosen, strict=True):
        env = checkpoint.make_env()
        achieved, length = run_episode(checkpoint.policy, env, np.array(desired, dtype=np.float32), horizon, seed)
        assert lane["achieved"] == achieved.tolist() and lane["length"] == length and lane["seed"] == seed
    # One clock: scrubbed to step 2 (index 1), each lane shows its own step 2 (or its last).
    scrub_to(page, 1)
    for i, (desired, horizon, seed) in enumerate(chosen):
        steps = records(checkpoint, desired, horizon, seed)
        expected = steps[min(1, len(steps) - 1)].accrued_return
        assert scoreboard(page, i, 2) == pytest.approx(expected.tolist(), abs=1e-9)
    link = parse_qs(urlsplit(page.url).query)
    assert link["step"] == ["1"] and [parsed(t) for t in link["t"]] == [(list(d), h, s) for d, h, s in chosen]
    again = page.context.new_page()
    again.goto(page.url)
    assert wait_until_played(again, 2) == lanes
    assert again.locator("#sbs-scrub").input_value() == "1"
    assert [scoreboard(again, i, 2) for i in range(2)] == [scoreboard(page, i, 2) for i in range(2)]
    again.close()


def test_three_bundled_lander_trade_offs_with_video_at_desktop_and_phone_width(
    page: Any, server: Server, screenshots: Path
) -> None:
    # The bundled lander (picked up live by the server): two landings and a crash.
    target = server.checkpoints_dir / BUNDLED_LANDER
    if not target.exists():
        shutil.copytree(ROOT / "checkpoints" / BUNDLED_LANDER, target)
    checkpoint = load_checkpoint(target)
    points = checkpoint.front.points
    landings = [p for p in points if p.achieved_return[0] > 0][:2]
    crash = min(points, key=lambda p: p.length)
    chosen = [(p.desired_return, round(p.desired_horizon), 0) for p in [*landings, crash]]
    query = urlencode([("checkpoint", BUNDLED_LANDER)] + [("t", trade_off(*c)) for c in chosen])
    page.goto(f"/side_by_side.html?{query}")
    lanes = wait_until_played(page, 3)
    for lane, (desired, horizon, seed) in zip(lanes, chosen, strict=True):
        env = checkpoint.make_env()
        achieved, length = run_episode(checkpoint.policy, env, np.array(desired, dtype=np.float32), horizon, seed)
        assert lane["achieved"] == pytest.approx(achieved.tolist(), abs=1e-9) and lane["length"] == length
    sources = page.eval_on_selector_all(".sbs-lane img", "(images) => images.map((i) => i.getAttribute('src'))")
    assert len(sources) == 3 and all(src.startswith("data:image/jpeg;base64,") for src in sources)
    # Every lane's returns are on the chart, one line per objective panel.
    lines = page.evaluate("() => document.getElementById('sbs-returns').data.filter((t) => t.meta).length")
    assert lines == 3 * 4
    page.wait_for_function("() => document.getElementById('sbs-play').getAttribute('aria-label') === 'Play'")
    longest = max(lane["length"] for lane in lanes)
    scrub_to(page, longest // 2)
    save_screenshot(page, screenshots / "side-by-side.png")

    # The same page on a phone's width (no second round of rollouts): nothing scrolls sideways.
    page.set_viewport_size({"width": 390, "height": 844})
    page.wait_for_function("() => document.getElementById('sbs-returns').clientWidth < 640")
    # every chart relays out after the resize, the last one later on a loaded machine: give the page
    # up to 5 s to stop scrolling sideways before judging it (a page that keeps scrolling still fails)
    with contextlib.suppress(PlaywrightTimeoutError):
        page.wait_for_function("() => document.documentElement.scrollWidth <= 390", timeout=5_000)
    width = page.evaluate("() => document.documentElement.scrollWidth")
    assert width <= 390, f"the page scrolls sideways at 390 px ({width} px wide)"
    assert wait_until_played(page, 3) == lanes
    save_screenshot(page, screenshots / "side-by-side-mobile.png")


def test_explore_opens_side_by_side_with_its_command(page: Any, server: Server) -> None:
    checkpoint = load_checkpoint(server.checkpoints_dir / CCDST)
    point = checkpoint.front.points[0]
    desired = [round(v, 3) for v in point.desired_return]
    horizon = round(point.desired_horizon)
    page.goto(f"/?checkpoint={CCDST}")
    page.wait_for_function("() => Number(document.getElementById('front-plots').dataset.frontPoints) > 0")
    for k, value in enumerate(desired):
        page.fill(f"#return-{k}", str(value))
    page.fill("#horizon", str(horizon))
    page.fill("#seed", "2")
    page.click("#side-by-side-link")
    page.wait_for_url("**/side_by_side.html?*")
    link = parse_qs(urlsplit(page.url).query)
    assert link["checkpoint"] == [CCDST] and parsed(link["t"][0]) == (desired, horizon, 2)
    lanes = wait_until_played(page)  # the typed command, and front points beside it
    env = checkpoint.make_env()
    achieved, _ = run_episode(checkpoint.policy, env, np.array(desired, dtype=np.float32), horizon, 2)
    assert lanes[0]["achieved"] == achieved.tolist()


def test_the_played_page_has_no_serious_accessibility_violations(page: Any) -> None:
    from test_accessibility import serious_violations

    page.goto(f"/side_by_side.html?checkpoint={CCDST}")
    wait_until_played(page)
    assert serious_violations(page) == []
