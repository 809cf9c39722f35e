"""Dependencies of the routes, as `Annotated` aliases (one import, no `Depends(...)` at call sites)."""

from __future__ import annotations

import hmac
from typing import Annotated
from urllib.parse import urlsplit

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.requests import HTTPConnection

from server.launcher import RunLauncher
from server.registry import CheckpointRegistry
from server.rollouts import RolloutRunner
from server.services import Services
from server.settings import Settings
from server.store_reader import StoreReader

_bearer = HTTPBearer(auto_error=False, description="required on POST endpoints when the server has a token")


def get_services(connection: HTTPConnection) -> Services:
    services: Services = connection.app.state.services
    return services


ServicesDep = Annotated[Services, Depends(get_services)]


def get_settings(services: ServicesDep) -> Settings:
    return services.settings


def get_registry(services: ServicesDep) -> CheckpointRegistry:
    return services.registry


def get_runner(services: ServicesDep) -> RolloutRunner:
    return services.runner


def get_store(services: ServicesDep) -> StoreReader:
    return services.store


def get_launcher(services: ServicesDep) -> RunLauncher:
    return services.launcher


SettingsDep = Annotated[Settings, Depends(get_settings)]
RegistryDep = Annotated[CheckpointRegistry, Depends(get_registry)]
RunnerDep = Annotated[RolloutRunner, Depends(get_runner)]
StoreDep = Annotated[StoreReader, Depends(get_store)]
LauncherDep = Annotated[RunLauncher, Depends(get_launcher)]


def token_matches(settings: Settings, presented: str | None) -> bool:
    """True when the server has no token or `presented` is it (compared in constant time)."""
    if settings.token is None:
        return True
    if presented is None:
        return False
    return hmac.compare_digest(presented.encode(), settings.token.get_secret_value().encode())


def origin_allowed(settings: Settings, origin: str | None) -> bool:
    """False for a browser request from a page on another host (cross-site request forgery): a
    page on any website can make the browser POST to 127.0.0.1 or open a websocket to it."""
    hosts = settings.trusted_hosts
    if origin is None or "*" in hosts:
        return True
    hostname = urlsplit(origin).hostname
    return hostname is not None and (hostname in hosts or f"[{hostname}]" in hosts)


def require_token(
    request: Request,
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """Mutating endpoints: same-site, and `Authorization: Bearer <token>` when the server has a token."""
    if not origin_allowed(settings, request.headers.get("origin")):
        raise HTTPException(403, "cross-site request refused (Origin is not this server)")
    if not token_matches(settings, None if credentials is None else credentials.credentials):
        raise HTTPException(401, "missing or wrong bearer token", headers={"WWW-Authenticate": "Bearer"})


Authorized = Depends(require_token)
