"""System: health and capacity, for the dashboard's status line, monitoring and the benchmark."""

from __future__ import annotations

from fastapi import APIRouter

from server.deps import ServicesDep, SettingsDep
from server.protocol import PROTOCOL_VERSION, Limits
from server.rollout_socket import server_limits, server_version
from server.schemas import Capacity, HealthResponse

router = APIRouter(prefix="/api", tags=["system"])


@router.get("/health", summary="Health and capacity")
def health(services: ServicesDep) -> HealthResponse:
    return HealthResponse(
        version=server_version(),
        protocol_version=PROTOCOL_VERSION,
        rollouts=Capacity(active=services.runner.active, capacity=services.runner.capacity),
        training_runs=Capacity(active=services.launcher.active, capacity=services.launcher.capacity),
        auth_required=services.settings.token is not None,
        viser_url=None if services.viewer is None else services.viewer.url,
    )


@router.get("/limits", summary="What a command may ask of this server")
def limits(settings: SettingsDep) -> Limits:
    """The same limits the rollout websocket's `hello` carries: largest horizon, rollout length,
    episodes per request, and the protocol's fixed bounds on returns, seeds and pacing."""
    return server_limits(settings)
