"""The explorer server: `create_app(settings)` builds the FastAPI app (tests call it in-process).

Routes: REST under /api (one router per resource: checkpoints, fronts, baselines, rollouts, runs,
plus system), the rollout websocket at /ws/rollout, plotly.js from the installed plotly package at
/vendor/plotly.min.js, and the dashboard's static files (frontend/) at /.
"""

from __future__ import annotations

import importlib.util
import logging
import re
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

import anyio
import torch
from fastapi import FastAPI, HTTPException
from fastapi.responses import FileResponse, HTMLResponse
from fastapi.staticfiles import StaticFiles
from starlette.middleware.gzip import GZipMiddleware
from starlette.middleware.trustedhost import TrustedHostMiddleware

from server.errors import install_error_handlers
from server.protocol import PROTOCOL_VERSION
from server.rollout_socket import server_version
from server.routers import (
    baselines,
    checkpoints,
    evaluations,
    exports,
    fronts,
    outcome_map,
    reliability,
    rollouts,
    runs,
    system,
)
from server.services import Services
from server.settings import Settings

logger = logging.getLogger(__name__)

MAX_BODY_BYTES = 1024 * 1024
_TOKEN_IN_QUERY = re.compile(r"([?&]token=)[^&\s\"']*", re.IGNORECASE)
# uvicorn logs each request's path with its query string: HTTP requests on "uvicorn.access",
# websocket handshakes ("WebSocket /ws/rollout?token=..." [accepted]) on "uvicorn.error".
_REQUEST_LOGGERS = ("uvicorn.access", "uvicorn.error")
_NO_DASHBOARD = """<!doctype html><meta charset="utf-8"><title>pcn-explorer</title>
<h1>pcn-explorer</h1><p>The dashboard's files are not in the frontend folder. The API is up:
see <a href="/docs">/docs</a>.</p>"""


class RedactTokens(logging.Filter):
    """Replaces the value of every `token=` query parameter in a log record with `[redacted]`:
    the websocket's token travels in its URL, which the access log would otherwise keep."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(_redact(arg) if isinstance(arg, str) else arg for arg in record.args)
        if isinstance(record.msg, str):
            record.msg = _redact(record.msg)
        return True


def _redact(text: str) -> str:
    return _TOKEN_IN_QUERY.sub(r"\1[redacted]", text)


def install_token_redaction() -> None:
    """Add RedactTokens to uvicorn's request loggers (once)."""
    for name in _REQUEST_LOGGERS:
        request_logger = logging.getLogger(name)
        if not any(isinstance(f, RedactTokens) for f in request_logger.filters):
            request_logger.addFilter(RedactTokens())


def plotly_js_path() -> Path | None:
    """plotly.min.js inside the installed plotly package (found without importing plotly)."""
    spec = importlib.util.find_spec("plotly")
    if spec is None or not spec.submodule_search_locations:
        return None
    path = Path(next(iter(spec.submodule_search_locations))) / "package_data" / "plotly.min.js"
    return path if path.is_file() else None


def _mount_frontend(app: FastAPI, frontend_dir: Path) -> None:
    plotly_js = plotly_js_path()

    @app.get("/vendor/plotly.min.js", include_in_schema=False)
    def plotly() -> FileResponse:
        if plotly_js is None:
            raise HTTPException(404, "plotly is not installed, so plotly.js cannot be served")
        return FileResponse(plotly_js, media_type="text/javascript", headers={"Cache-Control": "public, max-age=86400"})

    if (frontend_dir / "index.html").is_file():
        app.mount("/", StaticFiles(directory=frontend_dir, html=True), name="frontend")
    else:
        logger.warning("no %s: serving a placeholder page at /", frontend_dir / "index.html")

        @app.get("/", include_in_schema=False)
        def placeholder() -> HTMLResponse:
            return HTMLResponse(_NO_DASHBOARD)


def create_app(settings: Settings | None = None) -> FastAPI:
    """The app for `settings` (defaults: loopback, ./checkpoints, the default run store)."""
    settings = settings or Settings()
    settings.check_binding()
    install_token_redaction()
    torch.set_num_threads(settings.torch_threads)
    services = Services.from_settings(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        logger.info("serving checkpoints from %s, runs from %s", settings.checkpoints_dir, settings.store_path)
        await anyio.to_thread.run_sync(services.start_viewer)
        yield
        await anyio.to_thread.run_sync(services.close)

    app = FastAPI(
        title="pcn-explorer",
        version=server_version(),
        description="Explore the Pareto fronts learned by Pareto Conditioned Networks: checkpoints, "
        f"conditioned rollouts (websocket /ws/rollout, protocol version {PROTOCOL_VERSION}) and training runs.",
        lifespan=lifespan,
        max_body_size=MAX_BODY_BYTES,
    )
    app.state.services = services
    install_error_handlers(app)
    for module in (
        checkpoints,
        fronts,
        baselines,
        rollouts,
        reliability,
        outcome_map,
        runs,
        system,
        evaluations,
        exports,
    ):
        app.include_router(module.router)
    _mount_frontend(app, settings.frontend_dir)
    app.add_middleware(GZipMiddleware, minimum_size=1024)
    app.add_middleware(TrustedHostMiddleware, allowed_hosts=settings.trusted_hosts)
    return app
