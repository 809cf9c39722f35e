"""Keyboard and screen-reader use (issue 18 item 12): an axe-core scan of every page, served from the
pinned npm package (tests/e2e/package-lock.json, installed by `make test`), never a CDN, Explore
also with the outcome map drawn; and the front's points reachable and runnable from the keyboard
(the map's cells: test_outcome_map.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from e2e_helpers import CCDST, LANDER, Server, result

pytestmark = pytest.mark.e2e

AXE = Path(__file__).with_name("node_modules") / "axe-core" / "axe.min.js"
PAGES = [f"/?checkpoint={CCDST}", f"/?checkpoint={LANDER}", "/compare.html", "/monitor.html"]


def serious_violations(page: Any) -> list[str]:
    if not AXE.is_file():
        pytest.fail(f"axe-core is not installed at {AXE}: run `make axe` (npm ci in tests/e2e)")
    page.add_script_tag(path=str(AXE))
    found = page.evaluate(
        """async () => {
             const { violations } = await axe.run(document, { resultTypes: ['violations'] });
             return violations.filter((v) => v.impact === 'serious' || v.impact === 'critical')
               .map((v) => {
                 const where = v.nodes.slice(0, 3).map((n) => n.target.join(' ')).join(', ');
                 return `${v.id} (${v.impact}): ${v.help} — ${where}`;
               });
           }"""
    )
    return list(found)


@pytest.mark.parametrize("path", PAGES)
def test_no_serious_accessibility_violations(page: Any, path: str) -> None:
    page.goto(path)
    page.wait_for_load_state("networkidle")
    page.wait_for_timeout(1200)  # plots drawn, lists filled
    assert serious_violations(page) == []


def test_an_episode_page_has_no_serious_violations_either(page: Any) -> None:
    page.goto(f"/?checkpoint={CCDST}&return=-3,4.8&horizon=3&seed=0&speed=max")
    result(page)
    page.wait_for_timeout(500)
    assert serious_violations(page) == []


def test_explore_with_the_outcome_map_drawn_has_no_serious_violations(page: Any) -> None:
    """A small map, its current cell outlined and announced from the keyboard, scanned as it is."""
    page.goto(f"/?checkpoint={CCDST}&map=10")
    page.wait_for_function("() => document.getElementById('map-plot').dataset.state === 'done'", timeout=60_000)
    page.focus("#map-button")
    page.keyboard.press("Tab")
    page.keyboard.press("ArrowRight")
    assert page.evaluate("() => document.activeElement.id") == "map-plot"
    assert page.locator("#map-cell").inner_text().startswith("time asked")
    assert page.evaluate("() => document.getElementById('map-plot').layout.shapes.length") > 0
    assert serious_violations(page) == []


def test_front_points_can_be_run_from_the_keyboard(page: Any, server: Server) -> None:
    api = server.get(f"/api/checkpoints/{CCDST}/front")
    page.goto(f"/?checkpoint={CCDST}")
    page.wait_for_function("() => Number(document.getElementById('front-plots').dataset.frontPoints) > 0")
    page.select_option("#speed", "max")
    # The plot is one labelled figure; its toolbar is out of the Tab order.
    plot = page.locator("#front-plot")
    assert plot.get_attribute("role") == "figure" and "on the front" in plot.get_attribute("aria-label")
    assert page.locator("#front-plot .modebar-btn:not([tabindex='-1'])").count() == 0
    # Tab from the checkpoint picker reaches the table of points before anything else of the plot.
    page.focus("#checkpoint-select")
    page.keyboard.press("Tab")
    assert page.evaluate("() => document.activeElement.tagName") == "SUMMARY"
    # The focus is visible (a ring, not the browser's faint default or nothing).
    outline = page.evaluate("() => getComputedStyle(document.activeElement).outlineStyle")
    assert outline not in ("none", "")
    page.keyboard.press("Enter")  # open the table
    rows = page.locator("#points-table tbody tr")
    assert rows.count() == len(api["points"])
    last = len(api["points"]) - 1
    for _ in range(last + 1):
        page.keyboard.press("Tab")
    assert page.evaluate("() => document.activeElement.getAttribute('aria-label')") == f"Run point {last + 1}"
    page.keyboard.press("Enter")
    shown = result(page)
    assert page.locator("#result").get_attribute("data-compared") == "point"
    assert shown["desired_return"] == pytest.approx(api["points"][last]["desired_return"], abs=1e-3)
