"""Exports: an episode as a GIF or MP4 (imageio's encoders), and a checkpoint's offline HTML report."""

from __future__ import annotations

import base64
import json
import math
import re
from pathlib import Path
from typing import Any

import imageio.v3 as iio
import numpy as np
import pytest
from server_helpers import CCDST, LANDER, Trained

from agent.checkpoint import load_checkpoint
from agent.command import Command
from agent.evaluation import run_episode
from server.app import plotly_js_path
from server.exports import MAX_CLIP_FRAMES, clip_stride


def _point_command(trained: Trained, name: str, index: int = 0) -> tuple[Any, dict[str, Any]]:
    checkpoint = load_checkpoint(trained.checkpoint(name))
    point = checkpoint.front.points[index]
    return checkpoint, {"desired_return": point.desired_return, "desired_horizon": round(point.desired_horizon)}


def test_a_gif_holds_one_frame_per_step_of_the_episode_it_reports(client: Any, trained: Trained) -> None:
    checkpoint, command = _point_command(trained, CCDST)
    response = client.post(f"/api/checkpoints/{CCDST}/clips", json={**command, "seed": 3, "width": 200})
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "image/gif"
    assert 'filename="ccdst-tiny.gif"' in response.headers["content-disposition"]
    env = checkpoint.make_env()
    achieved, length = run_episode(
        checkpoint.policy, env, np.array(command["desired_return"]), command["desired_horizon"], 3
    )
    env.close()
    frames = iio.imread(response.content, extension=".gif", index=None)
    assert int(response.headers["x-episode-length"]) == length
    assert len(frames) == int(response.headers["x-clip-frames"]) == length  # CCDST: at most 6 steps, stride 1
    np.testing.assert_allclose(json.loads(response.headers["x-achieved-return"]), achieved, atol=1e-6)
    assert frames.shape[2] == 200 and frames.std() > 0  # downscaled, and a picture, not a blank


def test_an_mp4_of_a_long_episode_keeps_every_stride_th_frame_and_the_last(client: Any, trained: Trained) -> None:
    checkpoint, command = _point_command(trained, LANDER)
    response = client.post(f"/api/checkpoints/{LANDER}/clips", json={**command, "format": "mp4", "width": 160})
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "video/mp4"
    env = checkpoint.make_env()
    _, length = run_episode(checkpoint.policy, env, np.array(command["desired_return"]), command["desired_horizon"], 0)
    env.close()
    stride = clip_stride(length)
    assert clip_stride(1000) == 4 and clip_stride(MAX_CLIP_FRAMES) == 1 and clip_stride(MAX_CLIP_FRAMES + 1) == 2
    expected = math.ceil(length / stride) + (1 if (length - 1) % stride else 0)
    frames = iio.imread(response.content, extension=".mp4", plugin="FFMPEG", index=None)
    assert int(response.headers["x-episode-length"]) == length
    assert len(frames) == int(response.headers["x-clip-frames"]) == expected


@pytest.mark.parametrize(
    ("change", "status"),
    [
        ({"format": "webm"}, 422),
        ({"width": 5000}, 422),
        ({"fps": 0}, 422),
        ({"desired_return": [1.0, 2.0, 3.0]}, 422),  # CCDST has two objectives
        ({"desired_horizon": 0}, 422),
    ],
)
def test_clip_requests_out_of_bounds_are_refused(client: Any, trained: Trained, change: dict, status: int) -> None:
    _, command = _point_command(trained, CCDST)
    response = client.post(f"/api/checkpoints/{CCDST}/clips", json={**command, **change})
    assert response.status_code == status and response.json()["detail"]
    assert client.post("/api/checkpoints/nope/clips", json=command).status_code == 404


def test_the_report_is_one_offline_file_with_the_fronts_numbers(client: Any, trained: Trained) -> None:
    checkpoint = load_checkpoint(trained.checkpoint(CCDST))
    response = client.post(f"/api/checkpoints/{CCDST}/report", json={"points": [0, 1], "seed": 2, "width": 120})
    assert response.status_code == 200, response.text
    page = response.text
    assert response.headers["content-type"].startswith("text/html")
    # plotly.js inlined verbatim (its own strings name sites in links and map styles it never
    # fetches for a scatter plot; test_export.py's browser test records that nothing is fetched) ...
    inlined = re.search(r"<script>(.*?)</script>", page, re.S)[1]
    assert inlined == plotly_js_path().read_text(encoding="utf-8").replace("</script", "<\\/script")
    # ... and nothing else in the page names a URL at all: no src, href, url() or link to load
    outside_plotly = re.sub(r"data:image/gif;base64,[A-Za-z0-9+/=]+", "", page.replace(inlined, "", 1))
    assert not re.search(r"https?:|//[a-z]|url\(", outside_plotly.replace("</", ""), re.I)
    assert "<link" not in page and "<iframe" not in outside_plotly
    data = json.loads(re.search(r"<script type='application/json' id='report-data'>(.*?)</script>", page, re.S)[1])
    assert [p["achieved_return"] for p in data["points"]] == [p.achieved_return for p in checkpoint.front.points]
    env = checkpoint.make_env()
    for chosen in data["chosen"]:
        point = checkpoint.front.points[chosen["index"]]
        command = Command.for_checkpoint(checkpoint, point.desired_return, round(point.desired_horizon), 2000)
        achieved, length = run_episode(checkpoint.policy, env, command.desired_return, command.desired_horizon, 2)
        np.testing.assert_allclose(chosen["achieved_return"], achieved, atol=1e-6)
        assert chosen["length"] == length
    env.close()
    gifs = re.findall(r"src='data:image/gif;base64,([^']+)'", page)
    assert len(gifs) == 2
    assert [len(iio.imread(base64.b64decode(g), extension=".gif", index=None)) for g in gifs] == [
        c["length"] for c in data["chosen"]
    ]
    assert client.post(f"/api/checkpoints/{CCDST}/report", json={"points": [999]}).status_code == 422
    assert client.post(f"/api/checkpoints/{CCDST}/report", json={"points": [0, 0]}).status_code == 422


BUNDLED = Path(__file__).resolve().parents[2] / "checkpoints"


@pytest.mark.parametrize("name", sorted(p.name for p in BUNDLED.iterdir() if (p / "checkpoint.json").is_file()))
def test_every_bundled_checkpoint_exports_a_clip_and_a_report(make_client: Any, name: str) -> None:
    client = make_client(checkpoints_dir=BUNDLED)
    checkpoint = load_checkpoint(BUNDLED / name)
    point = checkpoint.front.points[0]
    command = {"desired_return": point.desired_return, "desired_horizon": round(point.desired_horizon)}
    # few small frames: MuJoCo renders in software here, a fraction of a second a frame
    response = client.post(f"/api/checkpoints/{name}/clips", json={**command, "width": 64, "max_frames": 3})
    assert response.status_code == 200, response.text
    env = checkpoint.make_env()
    achieved, length = run_episode(
        checkpoint.policy, env, np.array(point.desired_return), round(point.desired_horizon), 0
    )
    env.close()
    stride = clip_stride(length, 3)
    frames = iio.imread(response.content, extension=".gif", index=None)
    assert len(frames) == math.ceil(length / stride) + (1 if (length - 1) % stride else 0)
    assert int(response.headers["x-episode-length"]) == length
    np.testing.assert_allclose(json.loads(response.headers["x-achieved-return"]), achieved, atol=1e-5)
    page = client.post(f"/api/checkpoints/{name}/report", json={"clips": False}).text
    data = json.loads(re.search(r"<script type='application/json' id='report-data'>(.*?)</script>", page, re.S)[1])
    assert [p["achieved_return"] for p in data["points"]] == [p.achieved_return for p in checkpoint.front.points]
    assert data["objective_names"] == checkpoint.meta.spaces.objective_names and len(data["chosen"]) >= 1
