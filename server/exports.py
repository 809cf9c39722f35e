"""Exports for a presentation: an episode as a GIF or MP4, and a self-contained HTML report.

A clip is one rollout through the rollout generator (`agent.rollout.rollout_command`, as the
websocket streams it), with the environment's rgb_array render taken after a step exactly as the
stream takes its frames: after steps 0, stride, 2 * stride, ... and always after the last, where
the stride is 1 for an episode of at most `MAX_CLIP_FRAMES` steps and otherwise the smallest power
of two that keeps the frames to that many (`clip_stride`: a 1,000-step episode gets every 4th step,
251 frames). Frames are downscaled to the
asked width and encoded by imageio: GIF through Pillow, MP4 (H.264, yuv420p) through the ffmpeg
binary imageio-ffmpeg ships. No encoder is written here.

The report is one HTML file that opens offline with no server: plotly.js inlined (the file the
server serves at /vendor/plotly.min.js), the front and the chosen trade-offs as JSON in the page,
and each trade-off's clip as a base64 GIF. It loads nothing: no URL in it is fetched.
"""

from __future__ import annotations

import base64
import html
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from agent.checkpoint import Checkpoint
from agent.command import Command
from agent.rollout import rollout_command
from server.schemas import MAX_CLIP_FRAMES

MAX_CLIP_BYTES = 40 * 1024 * 1024
"""An encoded clip larger than this is refused (HTTP 413)."""


class ClipTooLargeError(ValueError):
    """The encoded clip is larger than MAX_CLIP_BYTES."""


@dataclass
class Clip:
    """An episode's frames and what it achieved."""

    frames: list[np.ndarray]
    steps: list[int]
    """The step (0-based) after which each frame was rendered."""
    achieved_return: np.ndarray
    length: int
    terminated: bool


def clip_stride(length: int, max_frames: int = MAX_CLIP_FRAMES) -> int:
    """The stride of a clip of a `length`-step episode: the smallest power of two that keeps the
    frames at steps 0, stride, 2 * stride, ... to at most `max_frames`."""
    stride = 1
    while math.ceil(length / stride) > max_frames:
        stride *= 2
    return stride


def _downscale(frame: np.ndarray, width: int) -> np.ndarray:
    image = Image.fromarray(np.ascontiguousarray(frame[..., :3]).astype(np.uint8))
    if image.width > width:
        height = max(2, round(image.height * width / image.width))
        image = image.resize((width, height), Image.Resampling.BILINEAR)
    # H.264 in yuv420p needs even sides: drop an odd last row or column
    array = np.asarray(image)
    return array[: array.shape[0] - array.shape[0] % 2, : array.shape[1] - array.shape[1] % 2]


def record_clip(
    checkpoint: Checkpoint,
    command: Command,
    seed: int | None,
    max_steps: int,
    width: int,
    max_frames: int = MAX_CLIP_FRAMES,
) -> Clip:
    """Roll the command out once and keep the frames a clip shows (blocking: a rollout thread's work).

    The frames are the env's render after steps 0, stride, 2 * stride, ... and after the last step,
    where the stride (`clip_stride` of the episode's length) doubles whenever the frames would
    otherwise pass `max_frames`: so the length need not be known in advance, and only the frames
    kept are rendered (MuJoCo's software rendering here takes a tenth of a second and more each)."""
    env = checkpoint.make_env(render_mode="rgb_array")
    frames: list[np.ndarray] = []
    steps: list[int] = []
    stride = 1
    achieved = np.zeros(checkpoint.policy.reward_dim)
    length, terminated = 0, False
    try:
        for record in rollout_command(checkpoint.policy, env, command, seed=seed, max_steps=max_steps):
            achieved, length, terminated = record.accrued_return, record.t + 1, record.terminated
            if record.t % stride == 0:
                frames.append(_downscale(np.asarray(env.render()), width))  # as the stream renders it
                steps.append(record.t)
                if len(frames) > max_frames:
                    stride *= 2
                    kept = [k for k, t in enumerate(steps) if t % stride == 0]
                    frames, steps = [frames[k] for k in kept], [steps[k] for k in kept]
            elif record.done:
                frames.append(_downscale(np.asarray(env.render()), width))
                steps.append(record.t)
    finally:
        env.close()
    return Clip(frames, steps, np.asarray(achieved, dtype=np.float64), length, terminated)


def encode_clip(frames: list[np.ndarray], kind: str, fps: float) -> bytes:
    """The frames as a GIF (Pillow) or an MP4 (ffmpeg, H.264), through imageio."""
    import imageio.v3 as iio

    if not frames:
        raise ValueError("the episode rendered no frames")
    stack = np.stack(frames)
    if kind == "gif":
        data = iio.imwrite("<bytes>", stack, extension=".gif", duration=1000.0 / fps, loop=0)
    elif kind == "mp4":
        data = iio.imwrite(
            "<bytes>",
            stack,
            extension=".mp4",
            plugin="FFMPEG",
            fps=fps,
            codec="libx264",
            pixelformat="yuv420p",
            macro_block_size=2,
            ffmpeg_log_level="error",
        )
    else:
        raise ValueError(f"unknown clip format {kind!r}")
    if len(data) > MAX_CLIP_BYTES:
        raise ClipTooLargeError(f"the clip is {len(data):,} bytes, more than the {MAX_CLIP_BYTES:,} allowed")
    return bytes(data)


# ----------------------------------------------------------------------------- the report
def default_points(achieved: np.ndarray, dominated: list[bool], count: int) -> list[int]:
    """Up to `count` front points to show: non-dominated ones spread along the first objective."""
    candidates = [i for i, d in enumerate(dominated) if not d] or list(range(len(dominated)))
    candidates.sort(key=lambda i: (achieved[i][0], i))
    if len(candidates) <= count:
        return candidates
    picks = np.linspace(0, len(candidates) - 1, count).round().astype(int)
    return [candidates[k] for k in dict.fromkeys(picks.tolist())]


@dataclass
class ReportItem:
    index: int
    desired_return: list[float]
    desired_horizon: float
    front_return: list[float]
    front_length: float
    clip: Clip | None
    seed: int | None
    gif: bytes | None


def _json_for_script(value: Any) -> str:
    """JSON safe inside a <script> element (no `</`, no `<!--`)."""
    return json.dumps(value, allow_nan=False).replace("</", "<\\/").replace("<!--", "<\\!--")


_STYLE = """
body{font:15px/1.45 system-ui,-apple-system,"Segoe UI",sans-serif;margin:0;color:#1f2330;background:#f6f7fb}
main{max-width:1100px;margin:0 auto;padding:24px}
h1{font-size:24px;margin:0 0 4px}h2{font-size:18px;margin:28px 0 8px}
.card{background:#fff;border:1px solid #e2e5ee;border-radius:10px;padding:16px;margin:12px 0}
.facts{display:flex;flex-wrap:wrap;gap:8px 24px;margin:8px 0}.facts div{min-width:120px}
.facts dt{font-size:12px;color:#5b6275}.facts dd{margin:0;font-weight:600}
#front{height:520px}
.tradeoffs{display:grid;grid-template-columns:repeat(auto-fill,minmax(320px,1fr));gap:14px}
.tradeoff h3{margin:0 0 6px;font-size:16px}.tradeoff img{max-width:100%;border-radius:6px;background:#eee}
table{border-collapse:collapse;width:100%;font-variant-numeric:tabular-nums}
th,td{padding:3px 6px;border-bottom:1px solid #eceef4;text-align:right}th:first-child,td:first-child{text-align:left}
.note{color:#5b6275;font-size:13px}
"""

_SCRIPT = """
(function () {
  const data = JSON.parse(document.getElementById("report-data").textContent);
  const names = data.objective_names;
  const dims = names.length;
  const pairs = [];
  for (let a = 0; a < dims; a++) for (let b = a + 1; b < dims; b++) pairs.push([a, b]);
  const columns = Math.min(pairs.length, 3);
  const rows = Math.ceil(pairs.length / columns);
  const traces = [];
  const layout = {showlegend: true, hovermode: "closest", margin: {l: 60, r: 20, t: 30, b: 50},
    grid: {rows: rows, columns: columns, pattern: "independent"}, legend: {orientation: "h", y: -0.15},
    paper_bgcolor: "#fff", plot_bgcolor: "#fff"};
  pairs.forEach(([a, b], k) => {
    const suffix = k === 0 ? "" : String(k + 1);
    const pts = data.points;
    const chosen = data.chosen.map((c) => pts[c.index]);
    traces.push({type: "scatter", mode: "markers", name: "front", meta: "front", legendgroup: "front",
      showlegend: k === 0, xaxis: "x" + suffix, yaxis: "y" + suffix,
      x: pts.map((p) => p.achieved_return[a]), y: pts.map((p) => p.achieved_return[b]),
      marker: {size: 10, color: pts.map((p) => (p.dominated ? "#c9cbd6" : "#4f46e5"))},
      hovertemplate: names[a] + " %{x:.4~f}<br>" + names[b] + " %{y:.4~f}<extra></extra>"});
    traces.push({type: "scatter", mode: "markers+text", name: "chosen trade-offs", meta: "chosen",
      legendgroup: "chosen", showlegend: k === 0, xaxis: "x" + suffix, yaxis: "y" + suffix,
      x: chosen.map((p) => p.achieved_return[a]), y: chosen.map((p) => p.achieved_return[b]),
      text: data.chosen.map((c, i) => String(i + 1)), textposition: "top center",
      marker: {size: 16, color: "rgba(0,0,0,0)", line: {color: "#e8590c", width: 2.5}},
      hoverinfo: "skip"});
    layout["xaxis" + suffix] = {title: {text: names[a]}, zeroline: false, gridcolor: "#eceef4"};
    layout["yaxis" + suffix] = {title: {text: names[b]}, zeroline: false, gridcolor: "#eceef4"};
  });
  Plotly.newPlot("front", traces, layout, {displaylogo: false, responsive: true, showLink: false})
    .then((gd) => { gd.dataset.drawn = "yes"; });
})();
"""


def _fmt(value: float) -> str:
    return f"{value:.4g}"


def _item_html(number: int, item: ReportItem, names: list[str]) -> str:
    rows = []
    clip = item.clip
    for k, name in enumerate(names):
        achieved = "" if clip is None else _fmt(float(clip.achieved_return[k]))
        rows.append(
            f"<tr><td>{html.escape(name)}</td><td>{_fmt(item.desired_return[k])}</td>"
            f"<td class='front-return'>{_fmt(item.front_return[k])}</td><td class='clip-return'>{achieved}</td></tr>"
        )
    rows.append(
        f"<tr><td>steps</td><td>{_fmt(item.desired_horizon)}</td><td>{_fmt(item.front_length)}</td>"
        f"<td>{'' if clip is None else clip.length}</td></tr>"
    )
    image = ""
    if item.gif is not None:
        data = base64.b64encode(item.gif).decode()
        image = f"<img alt='Trade-off {number}: the episode' src='data:image/gif;base64,{data}'>"
    seed = "random" if item.seed is None else str(item.seed)
    return (
        f"<section class='card tradeoff' data-index='{item.index}'><h3>Trade-off {number} "
        f"<span class='note'>(front point {item.index + 1})</span></h3>{image}"
        "<table><thead><tr><th></th><th>asked</th><th>front</th><th>this clip</th></tr></thead>"
        f"<tbody>{''.join(rows)}</tbody></table>"
        f"<p class='note'>The command asked, what the front's evaluation achieved, and this clip's episode "
        f"(seed {seed}).</p></section>"
    )


def render_report(
    checkpoint_id: str,
    env_name: str,
    meta: dict[str, Any],
    points: list[dict[str, Any]],
    items: list[ReportItem],
    plotly_js: str,
    created: str,
) -> str:
    """The report's HTML: everything inline, nothing fetched."""
    names: list[str] = meta["objective_names"]
    data = {
        "checkpoint": checkpoint_id,
        "env_id": meta["env_id"],
        "objective_names": names,
        "points": points,
        "chosen": [
            {
                "index": item.index,
                "desired_return": item.desired_return,
                "desired_horizon": item.desired_horizon,
                "achieved_return": None if item.clip is None else item.clip.achieved_return.tolist(),
                "length": None if item.clip is None else item.clip.length,
                "seed": item.seed,
            }
            for item in items
        ],
        "metrics": meta["metrics"],
        "steps": meta["steps"],
    }
    facts = [("Task", env_name), ("Objectives", ", ".join(names)), ("Trained for", f"{meta['steps']:,} steps")]
    facts += [("Front points", str(len(points)))]
    for key in ("hypervolume", "expected_utility", "fidelity"):
        value = meta["metrics"].get(key)
        if value is not None:
            facts.append((key.replace("_", " ").capitalize(), _fmt(value)))
    fact_html = "".join(f"<div><dt>{html.escape(t)}</dt><dd>{html.escape(v)}</dd></div>" for t, v in facts)
    items_html = "".join(_item_html(n + 1, item, names) for n, item in enumerate(items))
    title = f"{checkpoint_id}: {env_name}"
    return (
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>"
        "<meta name='viewport' content='width=device-width, initial-scale=1'>"
        f"<title>{html.escape(title)} · PCN Explorer report</title><style>{_STYLE}</style>"
        f"<script>{plotly_js}</script></head><body><main>"
        f"<h1>{html.escape(title)}</h1><p class='note'>A report of a Pareto Conditioned Network's learned "
        f"front, made by pcn-explorer on {html.escape(created)}. It needs no server and loads nothing.</p>"
        f"<dl class='facts card'>{fact_html}</dl>"
        "<h2>The learned front</h2><div class='card'><div id='front'></div>"
        "<p class='note'>Each dot is a front point's achieved return (grey: dominated by another point); the "
        "ringed numbers are the trade-offs below.</p></div>"
        f"<h2>Chosen trade-offs</h2><div class='tradeoffs'>{items_html}</div>"
        f"<script type='application/json' id='report-data'>{_json_for_script(data)}</script>"
        f"<script>{_SCRIPT}</script></main></body></html>"
    )


def read_plotly_js(path: Path | None) -> str:
    """plotly.min.js's text, made safe to inline in a <script> element."""
    if path is None:
        raise FileNotFoundError("plotly is not installed, so the report cannot inline plotly.js")
    return path.read_text(encoding="utf-8").replace("</script", "<\\/script")
