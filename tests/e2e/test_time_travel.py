"""Time travel: the monitor's front at a kept evaluation rolls out that evaluation's network, and
Explore picks any kept evaluation of a run, a live one included; the numbers are agent/'s."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

import numpy as np
import pytest
from e2e_helpers import CCDST, Server, click_point, point_position, result, save_screenshot

from agent.callbacks import Callback, StoreCallback
from agent.checkpoint import load_checkpoint
from agent.config import preset_config
from agent.evaluation import run_episode
from agent.kept_evaluations import evaluations_dir, kept_steps
from agent.pcn import PCNTrainer
from agent.store import RunStore

pytestmark = pytest.mark.e2e

RUN = f"{CCDST}-run"


def agent_rollout(folder: Path, desired_return: list[float], horizon: int, seed: int) -> tuple[list[float], int]:
    """What agent/ achieves with the kept network for this command and seed."""
    kept = load_checkpoint(folder)
    env = kept.make_env()
    try:
        achieved, length = run_episode(kept.policy, env, np.array(desired_return), horizon, seed)
    finally:
        env.close()
    return achieved.tolist(), length


def test_a_monitor_front_at_an_early_step_rolls_out_that_evaluations_network(
    page: Any, server: Server, screenshots: Path
) -> None:
    fronts = server.get(f"/api/runs/{RUN}/fronts")["fronts"]
    folder = evaluations_dir(server.store_path, RUN)
    assert kept_steps(folder) == [f["step"] for f in fronts]
    page.goto(f"/monitor.html?run={RUN}")
    page.wait_for_function(
        "(n) => document.getElementById('evolution-plot').dataset.fronts === String(n)", arg=len(fronts)
    )
    page.locator("#follow-latest").uncheck()
    page.locator("#front-step").fill("0")  # the first evaluation, not the run's result
    page.wait_for_function("() => document.getElementById('evolution-plot').dataset.keptNetwork === 'yes'")
    assert "network kept" in page.locator("#front-step-label").inner_text()
    save_screenshot(page, screenshots / "time-travel-monitor.png")
    step = fronts[0]["step"]
    points = [p for p in fronts[0]["points"] if p.get("achieved_return")]
    page.locator("#evolution-plot").scroll_into_view_if_needed()
    page.wait_for_timeout(300)
    click_point(page, point_position(page, "evolution-plot", 0, meta="current"))
    page.wait_for_url("**/?checkpoint=*")
    params = parse_qs(urlsplit(page.url).query)
    assert params["checkpoint"] == [f"{RUN}@{step}"]  # the state is in the link
    shown = result(page)
    assert page.locator("#checkpoint-select").input_value() == f"{RUN}@{step}"
    assert f"step {step}" in page.locator("#checkpoint-facts").inner_text()
    horizon = round(points[0]["desired_horizon"])
    achieved, length = agent_rollout(folder / str(step), points[0]["desired_return"], horizon, shown["seed"])
    assert shown["achieved_return"] == pytest.approx(achieved, abs=1e-9)
    assert shown["length"] == length
    # the evaluation rolled out is the one logged at that step: the same return as its front point
    assert shown["achieved_return"] == pytest.approx(points[0]["achieved_return"], abs=1e-5)


class _PauseAfterFirstEvaluation(Callback):
    """Holds the trainer until the page is open, then after its first evaluation, so the run is
    live while the page looks."""

    def __init__(self) -> None:
        self.page_open = threading.Event()
        self.evaluated = threading.Event()
        self.resume = threading.Event()

    def on_train_start(self, config: Any) -> None:
        self.page_open.wait(timeout=120)

    def on_evaluation(self, step: int, metrics: dict[str, float], points: list[dict[str, Any]]) -> None:
        if not self.evaluated.is_set():
            self.evaluated.set()
            self.resume.wait(timeout=120)


def test_explore_picks_an_evaluation_a_live_run_kept_a_moment_ago(page: Any, server: Server, screenshots: Path) -> None:
    run_id = "live-ccdst"
    config = preset_config("ccdst-v0", total_timesteps=600, seed=4, eval_every=200)
    store = RunStore(server.store_path)
    store.create_run(config.env_id, config.to_dict(), run_id=run_id)
    pause = _PauseAfterFirstEvaluation()
    trainer = PCNTrainer(config, [StoreCallback(store, run_id), pause])
    thread = threading.Thread(target=trainer.train, daemon=True)
    thread.start()
    try:
        # the page is open before the run has evaluated: the picker learns of the evaluation on focus
        page.goto(f"/?checkpoint={CCDST}")
        page.wait_for_function("() => Number(document.getElementById('front-plots').dataset.frontPoints) > 0")
        pause.page_open.set()
        assert pause.evaluated.wait(timeout=60)
        [step] = kept_steps(evaluations_dir(server.store_path, run_id))
        assert store.get_run(run_id).status == "running"
        evaluation = f"{run_id}@{step}"
        assert page.locator(f'#checkpoint-select option[value="{evaluation}"]').count() == 0
        page.focus("#checkpoint-select")
        page.wait_for_selector(f'#checkpoint-select option[value="{evaluation}"]', state="attached")
        label = page.locator(f'#checkpoint-select option[value="{evaluation}"]').inner_text()
        assert label.startswith(f"run {run_id} @ step {step}")
        page.select_option("#checkpoint-select", evaluation)
        page.wait_for_function(
            "(id) => document.getElementById('front-plots').dataset.checkpoint === id", arg=evaluation
        )
        front = server.get(f"/api/checkpoints/{evaluation}/front")["points"]
        page.wait_for_timeout(300)
        click_point(page, point_position(page, "front-plot", 0))
        shown = result(page)
        save_screenshot(page, screenshots / "time-travel-explore.png")
    finally:
        pause.page_open.set()
        pause.resume.set()
        thread.join(timeout=120)
        trainer.close()
        store.finish_run(run_id, "finished")
    assert parse_qs(urlsplit(page.url).query)["checkpoint"] == [evaluation]
    folder = evaluations_dir(server.store_path, run_id) / str(step)
    achieved, length = agent_rollout(
        folder, front[0]["desired_return"], round(front[0]["desired_horizon"]), shown["seed"]
    )
    assert shown["achieved_return"] == pytest.approx(achieved, abs=1e-9) and shown["length"] == length
