"""The Monitor page: runs from the store, live curves over server-sent events, the front's evolution."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from e2e_helpers import CCDST, Server, save_screenshot, trace

from agent.store import RunStore

pytestmark = pytest.mark.e2e


def metric_points(page: Any, curve: str) -> int:
    return int(page.locator(f"#curve-{curve}").get_attribute("data-points"))


def wait_for_points(page: Any, curve: str, count: int) -> None:
    page.wait_for_function(
        "([id, count]) => Number(document.getElementById(id).dataset.points) === count", arg=[f"curve-{curve}", count]
    )


def log_iterations(store: RunStore, run_id: str, steps: range) -> None:
    for step in steps:
        store.log_metrics(
            run_id, step, {"train/loss": 1.0 / (1 + step / 100), "train/steps_per_second": 900.0 + step % 7}
        )


def test_a_running_runs_curves_grow_as_the_trainer_writes(page: Any, server: Server) -> None:
    store = RunStore(server.store_path)
    run_id = store.create_run("ccdst-v0", {"env_id": "ccdst-v0", "total_timesteps": 2000, "seed": 3})
    try:
        log_iterations(store, run_id, range(100, 600, 100))
        page.goto(f"/monitor.html?run={run_id}")
        wait_for_points(page, "loss", 5)
        assert page.locator("#run-status").inner_text().lower() == "running"
        assert page.locator(f'.run-item[data-id="{run_id}"]').get_attribute("aria-selected") == "true"

        # The trainer writes while the page is open: the stream brings the new rows in.
        log_iterations(store, run_id, range(600, 900, 100))
        wait_for_points(page, "loss", 8)
        loss = trace(page, "curve-loss", "train/loss")
        assert loss is not None
        assert loss["x"] == list(range(100, 900, 100))
        assert page.locator("#run-live").get_attribute("data-live") == "true"

        # An evaluation: its metrics and its front arrive too.
        points = [{"desired_return": [-1.0, 1.0], "desired_horizon": 1, "achieved_return": [-1.0, 1.0], "length": 1}]
        store.log_metrics(run_id, 900, {"eval/hypervolume": 6.0, "eval/expected_utility": 0.5})
        store.log_front(run_id, 900, points)
        wait_for_points(page, "hypervolume", 1)
        page.wait_for_function("() => document.getElementById('evolution-plot').dataset.fronts === '1'")
        assert page.locator("#latest-hypervolume").inner_text() == "6"
    finally:
        store.finish_run(run_id, "finished")
    # The end of the run ends the stream, and the page says so.
    page.wait_for_function("() => document.getElementById('run-status').textContent === 'finished'")
    page.wait_for_function("() => document.getElementById('run-live').dataset.live === 'false'")


def test_a_finished_training_shows_its_curves_and_front_evolution(page: Any, server: Server, screenshots: Path) -> None:
    run_id = f"{CCDST}-run"  # the session's real training run
    expected = server.get(f"/api/runs/{run_id}/metrics?limit=10000")["metrics"]
    losses = [m for m in expected if m["name"] == "train/loss" and m["value"] is not None]
    fronts = server.get(f"/api/runs/{run_id}/fronts")["fronts"]
    assert len(fronts) >= 2
    page.goto(f"/monitor.html?run={run_id}")
    wait_for_points(page, "loss", len(losses))
    page.wait_for_function(
        "(n) => document.getElementById('evolution-plot').dataset.fronts === String(n)", arg=len(fronts)
    )
    # every evaluation's fidelity (commands delivered) is a curve of its own, the store's values
    fidelities = [m for m in expected if m["name"] == "eval/fidelity"]
    assert len(fidelities) == len(fronts) and all(0.0 <= m["value"] <= 1.0 for m in fidelities)
    wait_for_points(page, "fidelity", len(fidelities))
    shown = trace(page, "curve-fidelity", "eval/fidelity")
    assert shown is not None and shown["y"] == [m["value"] for m in fidelities]
    assert page.locator("#run-status").inner_text().lower() == "finished"
    assert page.locator("#run-explore").get_attribute("href") == f"/?checkpoint={CCDST}"
    # The slider walks back through the evaluations; earlier fronts stay faintly behind the current one.
    current = trace(page, "evolution-plot", "current")
    assert current is not None and len(current["x"]) == len(fronts[-1]["points"])
    page.locator("#front-step").fill("0")
    page.wait_for_function("() => document.getElementById('front-step-label').textContent.startsWith('evaluation 1 ')")
    first = trace(page, "evolution-plot", "current")
    assert first is not None and len(first["x"]) == len(fronts[0]["points"])
    page.locator("#front-step").fill(str(len(fronts) - 1))

    # The CCDST preset keeps its best evaluation: the curve rings it, the facts and the slider name it.
    kept_step = next(m["value"] for m in expected if m["name"] == "eval/kept_step")
    hypervolumes = {m["step"]: m["value"] for m in expected if m["name"] == "eval/hypervolume"}
    assert hypervolumes[kept_step] == max(hypervolumes.values())
    kept = trace(page, "curve-hypervolume", "kept")
    assert kept is not None and kept["x"] == [kept_step] and kept["y"] == [hypervolumes[kept_step]]
    assert f"best evaluation, step {kept_step:,.0f}" in page.locator("#run-facts").inner_text()
    kept_index = [f["step"] for f in fronts].index(kept_step)
    page.locator("#front-step").fill(str(kept_index))
    page.wait_for_function(
        "() => document.getElementById('front-step-label').textContent.includes(\" · kept (the run's result)\")"
    )
    page.locator("#front-step").fill(str(len(fronts) - 1))
    save_screenshot(page, screenshots / "monitor.png")


def test_a_run_started_from_a_preset_can_be_watched_and_stopped(page: Any, server: Server) -> None:
    page.goto("/monitor.html")
    page.wait_for_function("() => !document.getElementById('preset').disabled")
    page.select_option("#preset", "ccdst-v0")
    page.fill("#run-steps", "1000000")
    page.fill("#run-seed", "5")
    page.click("#start-run")
    page.wait_for_function("() => /[?]run=ccdst-v0-/.test(location.search)")
    run_id = page.url.split("run=")[1]
    # The trainer starts, reports, and its curves fill in live.
    page.wait_for_function("() => Number(document.getElementById('curve-loss').dataset.points) > 0", timeout=60_000)
    assert page.locator("#run-status").text_content() == "running"
    page.click("#stop-run")  # asks first: stopping cannot be undone
    assert "Really stop" in page.locator("#stop-run").inner_text()
    page.click("#stop-run")
    page.wait_for_function("() => document.getElementById('run-status').textContent === 'stopped'", timeout=60_000)
    run = server.get(f"/api/runs/{run_id}")
    assert run["status"] == "stopped" and run["seed"] == 5
