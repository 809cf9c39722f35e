"""Rollouts: one-shot (POST a command, get the achieved returns) and streamed (`/ws/rollout`)."""

from __future__ import annotations

import logging

import anyio
import numpy as np
from fastapi import APIRouter, HTTPException, Query, WebSocket

from agent.command import Command
from server.deps import Authorized, RegistryDep, ServicesDep, SettingsDep, origin_allowed, token_matches
from server.errors import error_responses
from server.jsonsafe import finite_list
from server.protocol import ErrorMessage
from server.rollout_socket import RolloutSocket
from server.routers.checkpoints import CheckpointId
from server.schemas import EpisodeOut, RolloutRequest, RolloutResult

router = APIRouter(tags=["rollouts"])
logger = logging.getLogger(__name__)

WS_POLICY_VIOLATION = 1008


@router.post(
    "/api/checkpoints/{checkpoint_id}/rollouts",
    summary="Roll out a command",
    dependencies=[Authorized],
    responses=error_responses(401, 403, 404, 409, 422, 429),
)
async def run_rollouts(
    checkpoint_id: CheckpointId,
    request: RolloutRequest,
    services: ServicesDep,
    registry: RegistryDep,
    settings: SettingsDep,
) -> RolloutResult:
    """Roll out the checkpoint's greedy policy conditioned on the command, `episodes` times with
    seeds seed, seed + 1, ... (as `pcn eval` does), and return what each achieved."""
    if request.episodes > settings.max_episodes:
        raise HTTPException(
            422, f"episodes {request.episodes} is above this server's maximum of {settings.max_episodes}"
        )
    checkpoint = await anyio.to_thread.run_sync(registry.load, checkpoint_id)
    try:
        command = Command.for_checkpoint(
            checkpoint, request.desired_return, request.desired_horizon, settings.max_horizon
        )
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from None
    results = await services.runner.episodes(checkpoint, command, request.seed, request.episodes)
    return RolloutResult(
        checkpoint=checkpoint_id,
        desired_return=finite_list(request.desired_return),  # as asked, not its float32 copy
        desired_horizon=command.desired_horizon,
        episodes=[
            EpisodeOut(seed=r.seed, achieved_return=finite_list(r.achieved_return), length=r.length) for r in results
        ],
        achieved_return=finite_list(np.mean([r.achieved_return for r in results], axis=0)),
    )


@router.websocket("/ws/rollout")
async def rollout_socket(
    websocket: WebSocket, services: ServicesDep, token: str | None = Query(None, max_length=1000)
) -> None:
    """The streamed rollout protocol of server/protocol.py (`?token=` when the server has one)."""
    await websocket.accept()
    settings = services.settings
    headers = websocket.headers
    same_origin = origin_allowed(settings, headers.get("origin"), headers.get("host"), websocket.url.scheme)
    if not same_origin or not token_matches(settings, token):
        error = ErrorMessage(
            code="unauthorized", message="missing or wrong token (pass ?token=...), or a page on another site"
        )
        await websocket.send_text(error.model_dump_json())
        await websocket.close(code=WS_POLICY_VIOLATION)
        return
    await RolloutSocket(websocket, services).serve()
