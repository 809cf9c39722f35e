"""Export for a presentation: the episode player's GIF/MP4 downloads and the checkpoint's offline
HTML report, opened from a file:// URL with the network off; the numbers are agent/'s."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import imageio.v3 as iio
import numpy as np
import pytest
from e2e_helpers import CCDST, LANDER, Server, result, save_screenshot

from agent.checkpoint import load_checkpoint
from agent.command import Command
from agent.evaluation import run_episode
from server.exports import clip_stride

pytestmark = pytest.mark.e2e


def run_point(page: Any, checkpoint: str, index: int) -> dict[str, Any]:
    """Open Explore on `checkpoint`, run front point `index` from the points table, wait for the result."""
    if f"checkpoint={checkpoint}" not in page.url:
        page.goto(f"/?checkpoint={checkpoint}")
        page.wait_for_function("() => Number(document.getElementById('front-plots').dataset.frontPoints) > 0")
    page.locator("#points-details summary").click()
    page.locator(f'button[aria-label="Run point {index + 1}"]').click()
    shown = result(page)
    page.wait_for_function("() => !document.getElementById('download-gif').disabled")
    page.locator("#points-details summary").click()
    return shown


def agent_episode(folder: Path, index: int, seed: int) -> tuple[list[float], int]:
    """What agent/ achieves for front point `index`'s command with this seed."""
    checkpoint = load_checkpoint(folder)
    point = checkpoint.front.points[index]
    command = Command.for_checkpoint(checkpoint, point.desired_return, round(point.desired_horizon), 2000)
    env = checkpoint.make_env()
    try:
        achieved, length = run_episode(checkpoint.policy, env, command.desired_return, command.desired_horizon, seed)
    finally:
        env.close()
    return achieved.tolist(), length


def test_the_episode_player_downloads_the_episode_as_a_gif_and_an_mp4(
    page: Any, server: Server, tmp_path: Path, screenshots: Path
) -> None:
    shown = run_point(page, CCDST, 0)
    achieved, length = agent_episode(server.checkpoints_dir / CCDST, 0, shown["seed"])
    assert shown["achieved_return"] == pytest.approx(achieved, abs=1e-9) and shown["length"] == length
    with page.expect_download() as download:
        page.click("#download-gif")
    gif = tmp_path / download.value.suggested_filename
    download.value.save_as(gif)
    assert gif.name == f"{CCDST}.gif"
    frames = iio.imread(gif, extension=".gif", index=None)
    assert len(frames) == length  # one frame after each step (at most 300 steps: every step)
    assert f"{length} frames of the {length}-step episode" in page.locator("#export-status").inner_text()
    save_screenshot(page, screenshots / "export-episode.png")

    # The 4-objective lander's episode as an MP4: every stride-th step's frame and the last.
    shown = run_point(page, LANDER, 0)
    achieved, length = agent_episode(server.checkpoints_dir / LANDER, 0, shown["seed"])
    assert shown["achieved_return"] == pytest.approx(achieved, abs=1e-6) and shown["length"] == length
    with page.expect_download() as download:
        page.click("#download-mp4")
    video = tmp_path / download.value.suggested_filename
    download.value.save_as(video)
    stride = clip_stride(length)
    frames = iio.imread(video, extension=".mp4", plugin="FFMPEG", index=None)
    assert len(frames) == math.ceil(length / stride) + (1 if (length - 1) % stride else 0)


def test_the_report_opens_offline_from_a_file_with_the_front_plotted(
    page: Any, browser: Any, server: Server, tmp_path: Path, screenshots: Path
) -> None:
    for index in (0, 1):
        run_point(page, CCDST, index)
    with page.expect_download() as download:
        page.click("#download-report")
    report = tmp_path / "report.html"
    download.value.save_as(report)

    context = browser.new_context(viewport={"width": 1200, "height": 900}, offline=True)
    offline = context.new_page()
    requests: list[str] = []
    errors: list[str] = []
    offline.on("request", lambda request: requests.append(request.url))
    offline.on("pageerror", lambda error: errors.append(str(error)))
    offline.on("console", lambda message: errors.append(message.text) if message.type == "error" else None)
    try:
        offline.goto(report.as_uri())
        offline.wait_for_function("() => document.getElementById('front').dataset.drawn === 'yes'", timeout=20_000)
        plotted = offline.evaluate(
            "() => document.getElementById('front').data.filter((t) => t.meta === 'front' && t.xaxis === 'x')"
            ".map((t) => [t.x, t.y])[0]"
        )
        data = json.loads(offline.locator("#report-data").text_content())
        cells = offline.locator(".tradeoff").evaluate_all(
            "nodes => nodes.map((n) => [Number(n.dataset.index),"
            " [...n.querySelectorAll('td.front-return')].map((c) => Number(c.textContent))])"
        )
        save_screenshot(offline, screenshots / "export-report.png")
    finally:
        context.close()
    assert not errors, errors
    assert all(url.startswith(("file:", "data:")) for url in requests), requests  # nothing fetched
    checkpoint = load_checkpoint(server.checkpoints_dir / CCDST)
    front = [p.achieved_return for p in checkpoint.front.points]
    assert plotted == [[p[0] for p in front], [p[1] for p in front]]
    assert [c["index"] for c in data["chosen"]] == [1, 0]  # the points run in Explore, the latest first
    for index, shown in cells:
        assert shown == pytest.approx(front[index], rel=1e-3)  # printed with 4 significant digits
    for chosen in data["chosen"]:
        achieved, length = agent_episode(server.checkpoints_dir / CCDST, chosen["index"], 0)
        assert chosen["achieved_return"] == pytest.approx(achieved, abs=1e-9) and chosen["length"] == length
    assert np.isfinite(np.array(front)).all()
