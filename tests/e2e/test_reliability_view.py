"""Reliability on Explore: the cloud on the front plot and the "k of N" counts are the evaluator's
own rollouts of the same command over the same seeds (computed here through agent/), and the share
link brings them back."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlencode, urlsplit

import numpy as np
import pytest
from e2e_helpers import LANDER, Server, save_screenshot, trace

from agent.checkpoint import load_checkpoint
from agent.evaluation import evaluate_command
from agent.reliability import run_seeds

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[2]
CAR = "mountain-car-stochastic"


@pytest.fixture
def car(server: Server) -> Path:
    """The bundled stochastic mountain car, added to the server's checkpoints (picked up live)."""
    target = server.checkpoints_dir / CAR
    if not target.exists():
        shutil.copytree(ROOT / "checkpoints" / CAR, target)
    return target


def evaluated(folder: Path, desired: list[float], horizon: int, first_seed: int, runs: int) -> np.ndarray:
    checkpoint = load_checkpoint(folder)
    env = checkpoint.make_env()
    point = evaluate_command(
        checkpoint.policy, env, np.array(desired, dtype=np.float32), horizon, run_seeds(first_seed, runs)
    )
    env.close()
    return np.array(point.achieved_returns)


def wait_for_runs(page: Any) -> dict[str, Any]:
    node = page.locator("#reliability-result")
    page.wait_for_selector("#reliability-result[data-complete='true']", timeout=60_000)
    return {
        "returns": json.loads(node.get_attribute("data-returns")),
        "seeds": json.loads(node.get_attribute("data-seeds")),
        "identical": node.get_attribute("data-identical") == "true",
        "counts": [
            (item.inner_text(), int(item.get_attribute("data-held")), int(item.get_attribute("data-runs")))
            for item in node.locator(".reliability-count").all()
        ],
    }


def test_the_stochastic_car_cloud_and_counts_are_evaluate_commands(
    page: Any, server: Server, car: Path, screenshots: Path
) -> None:
    point = load_checkpoint(car).front.points[1]
    desired = [round(v, 3) for v in point.desired_return]
    horizon = int(point.desired_horizon)
    query = {
        "checkpoint": CAR,
        "return": ",".join(str(v) for v in desired),
        "horizon": horizon,
        "seed": 4,
        "speed": "max",
        "runs": 12,
    }
    page.goto(f"/?{urlencode(query)}&cond=0>-80~fast&cond=steps<=100")
    shown = wait_for_runs(page)
    expected = evaluated(car, desired, horizon, 4, 12)
    np.testing.assert_array_equal(np.array(shown["returns"]), expected)
    assert shown["seeds"] == list(range(4, 16)) and not shown["identical"]
    fast = int(np.sum(expected[:, 0] > -80))
    assert shown["counts"][0][1:] == (fast, 12)
    assert f"fast (time > -80)\n{fast} of 12" in shown["counts"][0][0]
    assert shown["counts"][1][0].startswith("steps <= 100")
    # The cloud on the front plot: one teal dot per run, at the achieved return.
    page.wait_for_function("() => document.getElementById('front-plot').data.some((t) => t.meta === 'cloud')")
    cloud = trace(page, "front-plot", "cloud")
    assert cloud is not None
    np.testing.assert_array_equal(np.array([cloud["x"], cloud["y"]]).T, expected)
    # The screenshot shows what this view adds: the picker, the front with its cloud, the card.
    page.evaluate(
        """() => { for (const node of document.querySelectorAll('main.page > *')) {
                     if (!node.matches('.picker-card, .explore-grid, #reliability') && !node.hidden) {
                       node.hidden = true; node.dataset.shotHidden = "1"; } } }"""
    )
    save_screenshot(page, screenshots / "reliability.png")
    page.evaluate("() => { for (const node of document.querySelectorAll('[data-shot-hidden]')) node.hidden = false; }")

    # The share link carries the runs and the conditions and loads them back.
    link = parse_qs(urlsplit(page.url).query)
    assert link["runs"] == ["12"] and link["cond"] == ["0>-80~fast", "steps<=100"]
    again = page.context.new_page()
    again.goto(page.url)
    reloaded = wait_for_runs(again)
    assert reloaded["returns"] == shown["returns"] and reloaded["counts"] == shown["counts"]
    again.close()


def test_the_reliability_card_fits_a_phone(browser: Any, server: Server, car: Path, screenshots: Path) -> None:
    point = load_checkpoint(car).front.points[1]
    query = {
        "checkpoint": CAR,
        "return": ",".join(str(round(v, 3)) for v in point.desired_return),
        "horizon": int(point.desired_horizon),
        "seed": 0,
        "speed": "max",
        "runs": 10,
    }
    phone = browser.new_context(viewport={"width": 390, "height": 844}, base_url=server.url, device_scale_factor=2)
    page = phone.new_page()
    page.goto(f"/?{urlencode(query)}&cond=0>-80~fast")
    wait_for_runs(page)
    width = page.evaluate("() => document.documentElement.scrollWidth")
    assert width <= 390, f"the page scrolls sideways at 390 px ({width} px wide)"
    page.locator("#reliability").screenshot(path=screenshots / "reliability-mobile.png")
    phone.close()


def test_a_deterministic_lander_says_its_runs_are_one_episode(page: Any, server: Server) -> None:
    folder = server.checkpoints_dir / LANDER
    point = load_checkpoint(folder).front.points[0]
    desired = [round(v, 3) for v in point.desired_return]
    horizon = int(point.desired_horizon)
    query = {"checkpoint": LANDER, "return": ",".join(map(str, desired)), "horizon": horizon, "seed": 0}
    page.goto(f"/?{urlencode(query)}&speed=max")
    page.wait_for_selector("#reliability-conditions .condition-row")  # the lander's preset conditions
    page.fill("#reliability-runs", "101")
    page.click("#reliability-button")
    assert "from 1 to 100" in page.locator("#reliability-status").inner_text()
    page.fill("#reliability-runs", "3")
    page.click("#reliability-button")
    shown = wait_for_runs(page)
    expected = evaluated(folder, desired, horizon, 0, 3)
    np.testing.assert_array_equal(np.array(shown["returns"]), expected)
    assert shown["identical"]
    lands = int(np.sum(expected[:, 0] > 0))
    assert [count[1:] for count in shown["counts"]] == [(lands, 3), (int(np.sum(expected[:, 0] > -100)), 3)]
    assert shown["counts"][0][0].startswith("lands (landing > 0)")
    assert "no randomness" in page.locator(".reliability-identical").inner_text()


def test_the_card_with_results_has_no_serious_accessibility_violations(page: Any) -> None:
    from test_accessibility import serious_violations

    page.goto(f"/?checkpoint={LANDER}&runs=3")
    page.wait_for_function("() => Number(document.getElementById('front-plots').dataset.frontPoints) > 0")
    page.click("#reliability-button")
    wait_for_runs(page)
    assert serious_violations(page) == []
