"""Explore's command-to-outcome map and constraints (issue 20, items 1 and 3), in Chromium.

Every number the page shows is checked against `pcn eval`'s rollout of the same command, computed
here through agent/ (run_episode), never against today's values.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

import numpy as np
import pytest
from e2e_helpers import CCDST, LANDER, Server, result

from agent.checkpoint import load_checkpoint
from agent.evaluation import objective_range, run_episode, worst_shortfalls

pytestmark = pytest.mark.e2e

MAX_STEPS = 5000  # the server's default max_rollout_steps
REPO = Path(__file__).resolve().parents[2]


def open_explore(page: Any, query: str) -> None:
    page.goto(f"/{query}")
    page.wait_for_function("() => Number(document.getElementById('front-plots').dataset.frontPoints) > 0")


def draw_map(page: Any, size: int = 10) -> None:
    page.select_option("#map-size", str(size))
    page.click("#map-button")
    wait_for_map(page)


def wait_for_map(page: Any) -> None:
    page.wait_for_function("() => document.getElementById('map-plot').dataset.state === 'done'", timeout=60_000)


def heatmap(page: Any) -> dict[str, Any]:
    return page.evaluate(
        "() => { const t = document.getElementById('map-plot').data.find((d) => d.meta === 'map');"
        " return JSON.parse(JSON.stringify({x: t.x, y: t.y, z: t.z, text: t.text})); }"
    )


def cell_position(page: Any, x: float, y: float) -> tuple[float, float]:
    """Where a cell's centre is in the viewport (the map scrolled into view first)."""
    page.locator("#map-plot").scroll_into_view_if_needed()
    position = page.evaluate(
        """([x, y]) => {
             const gd = document.getElementById('map-plot');
             const xa = gd._fullLayout.xaxis, ya = gd._fullLayout.yaxis, box = gd.getBoundingClientRect();
             return { x: box.left + xa._offset + xa.l2p(x), y: box.top + ya._offset + ya.l2p(y) };
           }""",
        [x, y],
    )
    return position["x"], position["y"]


def number(text: str) -> float:
    return float(text.replace("−", "-").replace(",", ""))


def hovered(page: Any, position: tuple[float, float]) -> dict[str, Any]:
    """What the page shows on hovering a cell: the achieved values and the episode's length."""
    # Off the plot first, until the last cell's label is gone: read at once after a move, the label
    # can still be the previous cell's (Plotly redraws the hover on its next frame).
    page.mouse.move(1, 1)
    page.wait_for_function("() => !document.querySelector('#map-plot .hoverlayer .hovertext')")
    page.mouse.move(*position)
    label = page.locator("#map-plot .hoverlayer .hovertext").first
    label.wait_for(state="visible")
    text = label.text_content() or ""
    got = text[text.index("Got") : text.rindex("steps")]
    values = [number(v) for v in re.findall(r"[−-]?[\d,]*\.?\d+(?:e[−+-]?\d+)?", got)]
    return {"achieved": values[:-1], "length": int(values[-1]), "horizon": int(re.search(r"in (\d+) steps", text)[1])}  # type: ignore[index]


def shown_close(shown: list[float], expected: np.ndarray) -> bool:
    """The page writes three significant digits (ui.js fmt)."""
    return all(abs(s - e) <= max(5e-3, 6e-3 * abs(e)) for s, e in zip(shown, expected, strict=True))


def test_the_ccdst_map_shows_each_commands_rollout_and_plays_it(page: Any, server: Server, screenshots: Path) -> None:
    checkpoint = load_checkpoint(server.checkpoints_dir / CCDST)
    env = checkpoint.make_env()
    front = np.array([p.desired_return for p in checkpoint.front.points])
    open_explore(page, f"?checkpoint={CCDST}")
    page.select_option("#speed", "max")
    draw_map(page, 10)
    assert page.locator("#map-plot").get_attribute("data-cells") == "100"
    assert page.locator("#map-progress").is_hidden()
    status = page.locator("#map-status").inner_text()
    grid = heatmap(page)
    assert len(grid["x"]) == 10 and len(grid["y"]) == 10
    delivered = 0
    cell_returns = []
    for row in range(10):
        for column in range(10):
            desired = np.array([grid["x"][column], grid["y"][row]], dtype=np.float32)
            horizon = int(re.search(r"in (\d+) steps", grid["text"][row][column])[1])  # type: ignore[index]
            achieved, _ = run_episode(checkpoint.policy, env, desired, horizon, seed=0, max_steps=MAX_STEPS)
            cell_returns.append(achieved.tolist())
            shortfall = worst_shortfalls(desired, achieved, objective_range(front))[0]
            assert grid["z"][row][column] == pytest.approx(min(shortfall, 0.5), abs=1e-9)
            delivered += shortfall <= 0.05
    assert f"{delivered} of 100 delivered" in status
    # What a person sees on hovering three cells is what their commands achieve.
    for row, column in [(0, 0), (5, 7), (9, 9)]:
        desired = np.array([grid["x"][column], grid["y"][row]], dtype=np.float32)
        shown = hovered(page, cell_position(page, grid["x"][column], grid["y"][row]))
        achieved, length = run_episode(checkpoint.policy, env, desired, shown["horizon"], seed=0, max_steps=MAX_STEPS)
        assert shown_close(shown["achieved"], achieved), (shown, achieved)
        assert shown["length"] == length
    save_screenshot_of(page, "#outcome-map", screenshots / "outcome-map.png")
    # A click plays that cell's command in Explore's episode player: the same episode.
    row, column = 6, 3
    page.mouse.click(*cell_position(page, grid["x"][column], grid["y"][row]))
    shown = result(page)
    desired = np.array([grid["x"][column], grid["y"][row]], dtype=np.float32)
    assert shown["desired_return"] == pytest.approx(desired.tolist(), abs=1e-6)
    horizon = int(re.search(r"in (\d+) steps", grid["text"][row][column])[1])  # type: ignore[index]
    achieved, length = run_episode(checkpoint.policy, env, desired, horizon, seed=0, max_steps=MAX_STEPS)
    assert shown["achieved_return"] == pytest.approx(achieved.tolist(), abs=1e-9) and shown["length"] == length
    # The map is in the share link, and the link draws it again (from the cache).
    params = parse_qs(urlsplit(page.url).query)
    assert params["map"] == ["10"] and params["map_x"] == ["0"] and params["map_y"] == ["1"]
    page.goto(page.url)
    wait_for_map(page)
    assert heatmap(page)["z"] == grid["z"]
    assert "from the cache" in page.locator("#map-status").inner_text()
    # Bounds on the map: the cells that break them turn grey, and the front point or cell meeting
    # them with the most room (its smallest margin, on the map's ranges, largest) is played.
    bounds = {0: -4.0, 1: 3.0}
    for k, low in bounds.items():
        page.fill(f"#bound-min-{k}", str(low))
        page.locator(f"#bound-min-{k}").dispatch_event("change")
    breaks = [not all(c[k] >= low for k, low in bounds.items()) for c in cell_returns]
    z = heatmap(page)["z"]
    assert [z[i // 10][i % 10] < 0 for i in range(100)] == breaks
    page.click("#bounds-button")
    shown = result(page)
    ranges = objective_range(front)
    candidates = [p.achieved_return for p in checkpoint.front.points] + cell_returns
    margins = [min((c[k] - low) / ranges[k] for k, low in bounds.items()) for c in candidates]
    # CCDST is deterministic: the played episode achieves what the proposed candidate did.
    played = shown["achieved_return"]
    assert min((played[k] - low) / ranges[k] for k, low in bounds.items()) == pytest.approx(max(margins))
    assert page.locator("#bounds-result").get_attribute("data-held") == "true"
    page.locator("#bounds-reliability[data-runs='10']").wait_for()
    assert page.locator("#bounds-reliability").get_attribute("data-held") == "10"  # no randomness to differ
    save_screenshot_of(page, "#outcome-map", screenshots / "outcome-map-bounds.png")


def announced(page: Any) -> dict[str, Any]:
    """What the map's live region says of the current cell, read back into numbers."""
    text = page.locator("#map-cell").inner_text()
    match = re.fullmatch(
        r"time asked (\S+), treasure asked (\S+): achieved time (\S+), treasure (\S+) in (\d+) steps"
        r" \(asked (\d+)\), (.+)\. Column (\d+) of 10, row (\d+) of 10\.",
        text,
    )
    assert match, text
    return {
        "asked": [number(match[1]), number(match[2])],
        "achieved": [number(match[3]), number(match[4])],
        "length": int(match[5]),
        "horizon": int(match[6]),
        "verdict": match[7],
        "column": int(match[8]) - 1,
        "row": int(match[9]) - 1,
    }


def outlined(page: Any) -> list[dict[str, float]]:
    """The rectangles drawn on the map (the current cell's outline)."""
    return page.evaluate(
        "() => (document.getElementById('map-plot').layout.shapes ?? []).map(({x0, x1, y0, y1}) => ({x0, x1, y0, y1}))"
    )


def test_the_map_is_usable_from_the_keyboard(page: Any, server: Server) -> None:
    """Tab reaches the map, the arrows move an outlined cell, its numbers are said in words (those
    `pcn eval`'s rollout gets), and Enter plays it as a click does."""
    checkpoint = load_checkpoint(server.checkpoints_dir / CCDST)
    env = checkpoint.make_env()
    ranges = objective_range(np.array([p.desired_return for p in checkpoint.front.points]))
    open_explore(page, f"?checkpoint={CCDST}")
    page.select_option("#speed", "max")
    draw_map(page, 10)
    grid = heatmap(page)
    node = page.locator("#map-plot")
    assert node.get_attribute("role") == "application"
    assert node.get_attribute("aria-label").startswith("Outcome map: 100 commands, time across and treasure up")
    assert page.locator("#map-cell").get_attribute("aria-live") == "polite"
    # One cell the policy delivered and one it fell short of (by the server's shortfalls, the colours).
    delivered = next((r, c) for r in range(10) for c in range(10) if grid["z"][r][c] <= 0.05)
    short = next((r, c) for r in range(9, -1, -1) for c in range(10) if grid["z"][r][c] > 0.05)
    page.focus("#map-button")
    page.keyboard.press("Tab")
    assert page.evaluate("() => document.activeElement.id") == "map-plot"
    assert page.evaluate("() => getComputedStyle(document.activeElement).outlineStyle") not in ("none", "")
    assert announced(page)["row"] == 0 and announced(page)["column"] == 0  # it starts bottom left
    page.keyboard.press("ArrowDown")  # already at the bottom: it stays
    page.keyboard.press("End")
    assert announced(page)["column"] == 9
    page.keyboard.press("Home")
    position = (0, 0)
    for row, column in [short, delivered]:
        for key, steps in [("ArrowUp", row - position[0]), ("ArrowDown", position[0] - row)]:
            for _ in range(max(steps, 0)):
                page.keyboard.press(key)
        for key, steps in [("ArrowRight", column - position[1]), ("ArrowLeft", position[1] - column)]:
            for _ in range(max(steps, 0)):
                page.keyboard.press(key)
        position = (row, column)
        said = announced(page)
        assert (said["row"], said["column"]) == (row, column)
        desired = np.array([grid["x"][column], grid["y"][row]], dtype=np.float32)
        assert shown_close(said["asked"], desired), (said, desired)
        achieved, length = run_episode(checkpoint.policy, env, desired, said["horizon"], seed=0, max_steps=MAX_STEPS)
        assert shown_close(said["achieved"], achieved), (said, achieved)
        assert said["length"] == length
        assert f"in {said['horizon']} steps" in grid["text"][row][column]
        shortfall = worst_shortfalls(desired, achieved, ranges)[0]
        if (row, column) == delivered:
            assert said["verdict"] == "delivered" and shortfall <= 0.05
        else:
            percent = re.fullmatch(r"short by (\S+)% of a range", said["verdict"])
            assert percent and shortfall > 0.05, said
            assert number(percent[1]) == pytest.approx(shortfall * 100, rel=0.01)
        # The current cell is outlined on the plot, around its centre and inside its neighbours'.
        shapes = outlined(page)
        assert shapes, "no outline drawn"
        for shape in shapes:
            assert shape["x0"] < grid["x"][column] < shape["x1"] and shape["y0"] < grid["y"][row] < shape["y1"]
            assert shape["x1"] - shape["x0"] == pytest.approx(grid["x"][1] - grid["x"][0], rel=1e-6)
    # Enter plays the current cell in the episode player: its command, the episode pcn eval gets.
    page.keyboard.press("Enter")
    shown = result(page)
    row, column = delivered
    desired = np.array([grid["x"][column], grid["y"][row]], dtype=np.float32)
    assert shown["desired_return"] == pytest.approx(desired.tolist(), abs=1e-6)
    said = announced(page)
    achieved, length = run_episode(checkpoint.policy, env, desired, said["horizon"], seed=0, max_steps=MAX_STEPS)
    assert shown["achieved_return"] == pytest.approx(achieved.tolist(), abs=1e-9) and shown["length"] == length
    assert page.evaluate("() => document.activeElement.id") == "map-plot"  # the keys carry on
    # A bound the current cell breaks: it stays reachable and says so (the cell is greyed).
    page.fill("#bound-min-1", str(float(achieved[1]) + 1))
    page.locator("#bound-min-1").dispatch_event("change")
    page.focus("#map-plot")
    page.keyboard.press("ArrowLeft" if column else "ArrowRight")
    page.keyboard.press("ArrowRight" if column else "ArrowLeft")
    said = announced(page)
    assert (said["row"], said["column"]) == delivered
    assert said["verdict"] == "delivered, breaks a bound"
    assert heatmap(page)["z"][row][column] < 0
    # Blurred, the outline goes: a mouse user sees only the hover.
    page.focus("#map-button")
    page.wait_for_function("() => (document.getElementById('map-plot').layout.shapes ?? []).length === 0")


def save_screenshot_of(page: Any, selector: str, path: Path) -> None:
    """One card as a person sees it: no hover label, no focus ring, the sticky header not over it."""
    page.mouse.move(2, 2)
    page.evaluate(
        "() => { document.activeElement?.blur(); document.getElementById('app-header').style.position = 'static'; }"
    )
    page.wait_for_timeout(250)
    page.locator(selector).screenshot(path=path)
    page.evaluate("() => { document.getElementById('app-header').style.position = ''; }")


def best_by_margin(candidates: list[list[float]], bounds: dict[int, float], ranges: np.ndarray) -> int | None:
    """The test's own reading of the rule: meets every lower bound, largest smallest margin."""
    best, best_margin = None, -np.inf
    for i, achieved in enumerate(candidates):
        if all(achieved[k] >= low for k, low in bounds.items()):
            margin = min((achieved[k] - low) / ranges[k] for k, low in bounds.items())
            if margin > best_margin:
                best, best_margin = i, margin
    return best


def bundled(server: Server, name: str) -> str:
    """A bundled checkpoint, copied into the test server's folder (the registry picks it up)."""
    target = server.checkpoints_dir / f"bundled-{name}"
    if not target.exists():
        shutil.copytree(REPO / "checkpoints" / name, target)
    return target.name


def test_lander_bounds_narrow_the_front_propose_a_point_and_count_how_often_they_hold(
    page: Any, server: Server
) -> None:
    """The bundled lander (the tiny one never lands): "must land, main engine fuel at least -75"."""
    lander = bundled(server, "lunar-lander")
    checkpoint = load_checkpoint(server.checkpoints_dir / lander)
    points = checkpoint.front.points
    achieved = np.array([p.achieved_return for p in points])
    bounds = {0: 1.0, 2: -75.0}
    open_explore(page, f"?checkpoint={lander}")
    page.select_option("#speed", "max")
    page.uncheck("#video")  # frames say nothing here and cost the lander its render
    for k, low in bounds.items():
        page.fill(f"#bound-min-{k}", str(low))
        page.locator(f"#bound-min-{k}").dispatch_event("change")
    meets = [all(a[k] >= low for k, low in bounds.items()) for a in achieved]
    assert 0 < sum(meets) < len(points)
    assert f"{sum(meets)} of {len(points)} front points meet every bound" in page.locator("#bounds-status").inner_text()
    colours = page.evaluate(
        "() => document.getElementById('front-splom').data.find((d) => d.meta === 'front').marker.color"
    )
    assert [c == "#d5d9e1" for c in colours] == [not m for m in meets]
    parallel = page.evaluate(
        "() => document.getElementById('front-parallel').data[0].dimensions.map((d) => d.constraintrange ?? null)"
    )
    assert parallel[0][0] == 1.0 and parallel[2][0] == -75.0 and parallel[1] is None
    page.click("#bounds-button")
    shown = result(page)
    ranges = achieved.max(axis=0) - achieved.min(axis=0)
    ranges[ranges == 0] = 1
    expected = best_by_margin(achieved.tolist(), bounds, ranges)
    assert expected is not None
    assert shown["desired_return"] == pytest.approx(points[expected].desired_return, abs=1e-6)
    env = checkpoint.make_env()
    desired = np.array(shown["desired_return"], dtype=np.float32)
    horizon = round(points[expected].desired_horizon)
    episode, _ = run_episode(checkpoint.policy, env, desired, horizon, seed=shown["seed"], max_steps=MAX_STEPS)
    assert shown["achieved_return"] == pytest.approx(episode.tolist(), abs=1e-9)
    verdict = page.locator("#bounds-result")
    verdict.wait_for(state="visible")
    held = {k: bool(episode[k] >= low) for k, low in bounds.items()}
    assert verdict.get_attribute("data-held") == str(all(held.values())).lower()
    rows = page.locator("#bounds-result li")
    assert rows.count() == 2
    for i in range(2):
        k = int(rows.nth(i).get_attribute("data-objective"))
        assert rows.nth(i).get_attribute("data-held") == str(held[k]).lower()
    # How reliably: the reliability API's ten runs, seeds seed .. seed + 9, counted here too.
    page.wait_for_function("() => document.getElementById('bounds-reliability')?.dataset.runs === '10'")
    runs = [
        run_episode(checkpoint.policy, env, desired, horizon, seed=shown["seed"] + k, max_steps=MAX_STEPS)[0]
        for k in range(10)
    ]
    counted = sum(all(run[k] >= low for k, low in bounds.items()) for run in runs)
    assert page.locator("#bounds-reliability").get_attribute("data-held") == str(counted)
    # The bounds are in the share link (test_the_map_and_bounds_from_a_link_on_a_phone loads one back).
    params = parse_qs(urlsplit(page.url).query)
    assert params["at_least"] == ["1,,-75,"] and params["at_most"] == [",,,"]


def test_a_lander_map_holds_two_objectives_at_a_front_point(page: Any, server: Server) -> None:
    checkpoint = load_checkpoint(server.checkpoints_dir / LANDER)
    held_point = len(checkpoint.front.points) - 1
    held = checkpoint.front.points[held_point].desired_return
    open_explore(page, f"?checkpoint={LANDER}&map=10&map_x=1&map_y=2&map_held={held_point}")
    wait_for_map(page)
    assert page.locator("#map-held").input_value() == str(held_point)
    grid = heatmap(page)
    env = checkpoint.make_env()
    for row, column in [(0, 9), (7, 2)]:
        desired = np.array([held[0], grid["x"][column], grid["y"][row], held[3]], dtype=np.float32)
        shown = hovered(page, cell_position(page, grid["x"][column], grid["y"][row]))
        achieved, length = run_episode(checkpoint.policy, env, desired, shown["horizon"], seed=0, max_steps=MAX_STEPS)
        assert shown_close(shown["achieved"], achieved), (shown, achieved)
        assert shown["length"] == length


def test_the_map_and_bounds_from_a_link_on_a_phone(phone: Any, server: Server, screenshots: Path) -> None:
    front = server.get(f"/api/checkpoints/{CCDST}/front")["points"]
    low = min(p["achieved_return"][0] for p in front)
    open_explore(phone, f"?checkpoint={CCDST}&map=10&at_least={low},")
    wait_for_map(phone)
    assert float(phone.locator("#bound-min-0").input_value()) == low
    assert json.loads(phone.locator("#map-plot").get_attribute("data-cells")) == 100
    phone.wait_for_timeout(400)
    assert phone.evaluate("() => document.documentElement.scrollWidth") <= 390
    save_screenshot_of(phone, "#outcome-map", screenshots / "outcome-map-mobile.png")
