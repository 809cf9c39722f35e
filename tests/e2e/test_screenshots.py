"""Every page at phone width (390 x 844), as docs/screenshots shows it (`make screenshots`); the
desktop screenshots (1400 px) are taken by the page's own tests. Each also checks what a phone
needs: nothing wider than the screen."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from e2e_helpers import CCDST, LANDER, result, save_screenshot

pytestmark = pytest.mark.e2e


def fits(page: Any) -> None:
    assert page.evaluate("() => document.documentElement.scrollWidth") <= 390


@pytest.mark.parametrize(("name", "checkpoint"), [("explore-mobile", CCDST), ("explore-lander-mobile", LANDER)])
def test_explore_on_a_phone(phone: Any, screenshots: Path, name: str, checkpoint: str) -> None:
    phone.goto(f"/?checkpoint={checkpoint}")
    phone.wait_for_function("() => Number(document.getElementById('front-plots').dataset.frontPoints) > 0")
    phone.select_option("#speed", "max")
    phone.click("#run-button")
    result(phone)
    phone.wait_for_timeout(600)
    fits(phone)
    save_screenshot(phone, screenshots / f"{name}.png")


def test_compare_on_a_phone(phone: Any, screenshots: Path) -> None:
    phone.goto("/compare.html")
    phone.wait_for_selector("#scores tbody tr")
    phone.wait_for_timeout(600)
    fits(phone)
    save_screenshot(phone, screenshots / "compare-mobile.png")


def test_monitor_on_a_phone(phone: Any, screenshots: Path) -> None:
    phone.goto(f"/monitor.html?run={CCDST}-run")
    phone.wait_for_function("() => Number(document.getElementById('evolution-plot').dataset.fronts) > 0")
    phone.wait_for_timeout(600)
    fits(phone)
    save_screenshot(phone, screenshots / "monitor-mobile.png")
