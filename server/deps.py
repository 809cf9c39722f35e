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


_DEFAULT_PORTS = {"http": 80, "https": 443, "ws": 80, "wss": 443}


def _host_and_port(netloc: str, scheme: str) -> tuple[str, int | None] | None:
    """(lower-case host name, port with the scheme's default filled in) of a `host[:port]`; None if malformed."""
    try:
        parts = urlsplit(f"{scheme}://{netloc}")
        port = parts.port
    except ValueError:
        return None
    if parts.hostname is None:
        return None
    return parts.hostname.lower(), port if port is not None else _DEFAULT_PORTS.get(scheme)


def origin_allowed(settings: Settings, origin: str | None, host: str | None = None, scheme: str = "http") -> bool:
    """False for a browser request from a page of another origin (cross-site request forgery): a
    page on any website, or another server on this machine (another port), can make the browser
    POST to 127.0.0.1 or open a websocket to it.

    A request without Origin (not a browser's cross-site request) is allowed. Otherwise the Origin's
    scheme-qualified host and port must be the request's own Host (the same origin: the port
    counts, and `scheme`, the request's, decides the Host's default port), and its host name one of
    the trusted hosts (unless any host is trusted)."""
    if origin is None:
        return True
    try:
        parts = urlsplit(origin)
    except ValueError:
        return False
    if parts.scheme not in ("http", "https") or parts.path not in ("", "/"):
        return False  # "null" (a sandboxed or file:// page) included
    origin_host = _host_and_port(parts.netloc, parts.scheme)
    if origin_host is None:
        return False
    hosts = settings.trusted_hosts
    name = origin_host[0]
    if "*" not in hosts and name not in hosts and f"[{name}]" not in hosts:
        return False
    return host is None or origin_host == _host_and_port(host, scheme)


def require_token(
    request: Request,
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """Mutating endpoints: same-site, and `Authorization: Bearer <token>` when the server has a token."""
    if not origin_allowed(settings, request.headers.get("origin"), request.headers.get("host"), request.url.scheme):
        raise HTTPException(403, "cross-site request refused (Origin is not this server)")
    if not token_matches(settings, None if credentials is None else credentials.credentials):
        raise HTTPException(401, "missing or wrong bearer token", headers={"WWW-Authenticate": "Bearer"})


Authorized = Depends(require_token)
