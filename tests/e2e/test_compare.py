"""The Compare page: fronts of one task overlaid, with their scores."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from e2e_helpers import CCDST, LANDER, Server, save_screenshot, trace

pytestmark = pytest.mark.e2e


def test_overlays_a_tasks_fronts_with_the_known_front_and_scores(page: Any, server: Server, screenshots: Path) -> None:
    api = server.get(f"/api/checkpoints/{CCDST}/front")
    page.goto(f"/compare.html?env=ccdst-v0&show={CCDST},known")
    page.wait_for_function("() => document.getElementById('overlay-plots').dataset.sources === '2'")
    front = trace(page, "compare-plot", f"ckpt:{CCDST}")
    assert front is not None and len(front["x"]) == len(api["points"])
    known = trace(page, "compare-plot", "known")
    assert known is not None and len(known["x"]) == len(api["true_front"])
    assert page.locator("#scores tbody tr").count() == 1
    assert CCDST in page.locator("#scores tbody").inner_text()
    save_screenshot(page, screenshots / "compare.png")

    # Unticking a front takes it off the plot (and out of the link).
    page.locator(f'input[data-key="ckpt:{CCDST}"]').uncheck()
    page.wait_for_function("() => document.getElementById('overlay-plots').dataset.sources === '1'")
    assert trace(page, "compare-plot", f"ckpt:{CCDST}") is None


def test_four_objective_fronts_are_compared_on_parallel_axes(page: Any) -> None:
    page.goto(f"/compare.html?env=mo-lunar-lander-continuous-deterministic-v0&show={LANDER}")
    page.wait_for_function("() => document.getElementById('overlay-plots').dataset.sources === '1'")
    assert page.locator("#compare-parallel").count() == 1
    assert trace(page, "compare-splom", f"ckpt:{LANDER}") is not None
