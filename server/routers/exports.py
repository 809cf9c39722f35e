"""Exports for a presentation: an episode as a GIF or MP4, a checkpoint's self-contained HTML report.

Both roll out through the rollout generator in a rollout slot (429 when none is free), like any
rollout; what they return is bounded (`server.exports`: at most MAX_CLIP_FRAMES frames a clip, the
server's max_rollout_steps, MAX_CLIP_BYTES a clip, MAX_REPORT_POINTS trade-offs a report).
"""

from __future__ import annotations

import json
import logging
import re
from datetime import UTC, datetime
from typing import Any

import anyio
import numpy as np
from fastapi import APIRouter, HTTPException
from fastapi.responses import Response

from agent.buffer import non_dominated_mask
from agent.checkpoint import Checkpoint
from agent.command import Command
from server.deps import Authorized, RegistryDep, ServicesDep, SettingsDep
from server.errors import ErrorResponse, error_responses
from server.exports import (
    Clip,
    ClipTooLargeError,
    ReportItem,
    default_points,
    encode_clip,
    read_plotly_js,
    record_clip,
    render_report,
)
from server.jsonsafe import finite_json
from server.routers.checkpoints import CheckpointId
from server.schemas import ClipRequest, ReportRequest

router = APIRouter(tags=["exports"])
logger = logging.getLogger(__name__)

DEFAULT_REPORT_POINTS = 5
_MEDIA = {"gif": "image/gif", "mp4": "video/mp4"}
_TOO_LARGE: dict[int | str, dict[str, Any]] = {
    413: {"model": ErrorResponse, "description": "The export would be too large"}
}


def _file_name(checkpoint_id: str, suffix: str) -> str:
    return re.sub(r"[^A-Za-z0-9._+-]", "_", checkpoint_id.replace("@", "-step")) + suffix


def _command(checkpoint: Checkpoint, desired_return: list[float], horizon: int, max_horizon: int) -> Command:
    try:
        return Command.for_checkpoint(checkpoint, desired_return, horizon, max_horizon)
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from None


def _make_clip(checkpoint: Checkpoint, command: Command, request: ClipRequest, max_steps: int) -> tuple[bytes, Clip]:
    clip = record_clip(checkpoint, command, request.seed, max_steps, request.width, request.max_frames)
    return encode_clip(clip.frames, request.format, request.fps), clip


@router.post(
    "/api/checkpoints/{checkpoint_id}/clips",
    summary="An episode as a GIF or MP4",
    dependencies=[Authorized],
    responses={
        **error_responses(401, 403, 404, 409, 422, 429),
        **_TOO_LARGE,
        200: {"content": {"image/gif": {}, "video/mp4": {}}, "description": "the clip"},
    },
    response_class=Response,
)
async def episode_clip(
    checkpoint_id: CheckpointId,
    request: ClipRequest,
    services: ServicesDep,
    registry: RegistryDep,
    settings: SettingsDep,
) -> Response:
    """Roll the command out once (seed as given) and return the environment's frames as a GIF
    (Pillow) or MP4 (H.264, ffmpeg), encoded by imageio. Headers: `X-Clip-Frames` (frames in the
    clip), `X-Episode-Length` (steps the episode took), `X-Achieved-Return` (its return, JSON)."""
    checkpoint = await anyio.to_thread.run_sync(registry.load, checkpoint_id)
    command = _command(checkpoint, request.desired_return, request.desired_horizon, settings.max_horizon)
    try:  # the environment cannot render, the encoder failed: RolloutFailedError, as rollouts say it
        data, clip = await services.runner.call(
            _make_clip,
            checkpoint,
            command,
            request,
            settings.max_rollout_steps,
            failure="the clip could not be made",
            passes=(ClipTooLargeError,),
        )
    except ClipTooLargeError as exc:
        raise HTTPException(413, str(exc)) from None
    name = _file_name(checkpoint_id, f".{request.format}")
    headers = {
        "Content-Disposition": f'attachment; filename="{name}"',
        "X-Clip-Frames": str(len(clip.frames)),
        "X-Episode-Length": str(clip.length),
        "X-Achieved-Return": json.dumps(finite_json(clip.achieved_return.tolist())),
        "Access-Control-Expose-Headers": "X-Clip-Frames, X-Episode-Length, X-Achieved-Return",
    }
    return Response(data, media_type=_MEDIA[request.format], headers=headers)


def _report_items(
    checkpoint: Checkpoint, request: ReportRequest, indices: list[int], max_horizon: int, max_steps: int
) -> list[ReportItem]:
    items = []
    for index in indices:
        point = checkpoint.front.points[index]
        command = Command.for_checkpoint(checkpoint, point.desired_return, round(point.desired_horizon), max_horizon)
        clip = gif = None
        if request.clips:
            clip = record_clip(checkpoint, command, request.seed, max_steps, request.width, request.clip_frames)
            gif = encode_clip(clip.frames, "gif", 20.0)
        items.append(
            ReportItem(
                index=index,
                desired_return=list(point.desired_return),
                desired_horizon=point.desired_horizon,
                front_return=list(point.achieved_return),
                front_length=point.length,
                clip=clip,
                seed=request.seed,
                gif=gif,
            )
        )
    return items


@router.post(
    "/api/checkpoints/{checkpoint_id}/report",
    summary="A self-contained HTML report",
    dependencies=[Authorized],
    responses={**error_responses(401, 403, 404, 409, 422, 429), **_TOO_LARGE, 200: {"content": {"text/html": {}}}},
    response_class=Response,
)
async def checkpoint_report(
    checkpoint_id: CheckpointId,
    request: ReportRequest,
    services: ServicesDep,
    registry: RegistryDep,
    settings: SettingsDep,
) -> Response:
    """One HTML file that opens offline with no server: the front plotted (plotly.js inlined), the
    chosen trade-offs with their commands, the front's achieved returns and a clip of each (a
    base64 GIF, with the clip's own achieved return). Nothing in it is fetched from anywhere."""
    checkpoint = await anyio.to_thread.run_sync(registry.load, checkpoint_id)
    points = checkpoint.front.points
    if request.points is not None and any(i >= len(points) for i in request.points):
        raise HTTPException(422, f"points: this front has {len(points)} points (indices 0 to {len(points) - 1})")
    achieved = np.array([p.achieved_return for p in points], dtype=np.float64).reshape(len(points), -1)
    dominated = (~non_dominated_mask(achieved)).tolist() if len(points) else []
    indices = request.points
    if indices is None:
        indices = default_points(achieved, dominated, DEFAULT_REPORT_POINTS)
    from server.app import plotly_js_path  # here: server.app imports this router

    try:
        plotly_js = await anyio.to_thread.run_sync(read_plotly_js, plotly_js_path())
    except FileNotFoundError as exc:
        raise HTTPException(409, str(exc)) from None
    try:
        items = await services.runner.call(
            _report_items,
            checkpoint,
            request,
            indices,
            settings.max_horizon,
            settings.max_rollout_steps,
            failure="the report could not be made",
            passes=(ClipTooLargeError,),
        )
    except ClipTooLargeError as exc:
        raise HTTPException(413, str(exc)) from None
    meta = checkpoint.meta
    front_points = [{**p.model_dump(), "dominated": d} for p, d in zip(points, dominated, strict=True)]
    summary = {
        "env_id": meta.env.id,
        "objective_names": meta.spaces.objective_names,
        "metrics": finite_json(meta.metrics),
        "steps": meta.steps,
    }
    created = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    page = render_report(checkpoint_id, meta.env.id, summary, front_points, items, plotly_js, created)
    headers = {"Content-Disposition": f'attachment; filename="{_file_name(checkpoint_id, "-report.html")}"'}
    return Response(page, media_type="text/html; charset=utf-8", headers=headers)
