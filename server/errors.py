"""Every error the API returns has one shape, `{"detail": "<what is wrong>"}`, and a 4xx status.

Domain exceptions raised by the registry, the rollout runner, the launcher and the store reader
are mapped to statuses here, once, so routes raise what they mean and never build responses.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException

from server.jsonsafe import finite_json
from server.launcher import RunNotManagedError, RunNotRunningError, TrainingBusyError
from server.registry import BrokenCheckpointError, CheckpointNotFoundError
from server.rollouts import RolloutBusyError, RolloutFailedError
from server.store_reader import StoreUnavailableError

logger = logging.getLogger(__name__)


class ErrorResponse(BaseModel):
    """The body of every 4xx and 5xx response."""

    detail: str
    errors: list[dict[str, Any]] | None = None
    """For 422: each invalid field, as pydantic reports it."""


class RunNotFoundError(LookupError):
    def __init__(self, run_id: str) -> None:
        super().__init__(f"no run with id {run_id!r}")


_DESCRIPTIONS = {
    400: "Malformed request",
    401: "Missing or wrong bearer token",
    403: "Cross-site request refused",
    404: "Unknown checkpoint or run",
    409: "The resource cannot do that in its current state",
    422: "Invalid parameters or body",
    429: "At capacity; retry shortly",
    503: "The run store cannot be read",
}


def error_responses(*statuses: int, streaming: bool = False) -> dict[int | str, dict[str, Any]]:
    """OpenAPI `responses` entries for the given error statuses (all with JSON ErrorResponse bodies).

    `streaming`: for routes whose response class is not JSON (server-sent events), where FastAPI
    would document the error bodies under the stream's media type; they are JSON all the same.
    """
    if streaming:
        content = {"application/json": {"schema": {"$ref": "#/components/schemas/ErrorResponse"}}}
        return {status: {"content": content, "description": _DESCRIPTIONS[status]} for status in statuses}
    return {status: {"model": ErrorResponse, "description": _DESCRIPTIONS[status]} for status in statuses}


_STATUS: list[tuple[type[Exception], int]] = [
    (CheckpointNotFoundError, 404),
    (RunNotFoundError, 404),
    (BrokenCheckpointError, 409),
    (RunNotManagedError, 409),
    (RunNotRunningError, 409),
    (RolloutFailedError, 409),
    (RolloutBusyError, 429),
    (TrainingBusyError, 429),
    (StoreUnavailableError, 503),
]


def _json(status: int, detail: str, headers: dict[str, str] | None = None, **extra: Any) -> JSONResponse:
    body = ErrorResponse(detail=detail, **extra).model_dump(exclude_none=True)
    return JSONResponse(status_code=status, content=body, headers=headers)


def _field(loc: tuple[Any, ...] | list[Any]) -> str:
    return ".".join(str(part) for part in loc) or "request"


async def _validation_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = [{"loc": list(e["loc"]), "msg": e["msg"], "type": e["type"]} for e in exc.errors()]
    detail = "; ".join(f"{_field(e['loc'])}: {e['msg']}" for e in errors[:3])
    if len(errors) > 3:
        detail += f" (and {len(errors) - 3} more)"
    return _json(422, detail or "invalid request", errors=finite_json(jsonable_encoder(errors)))


async def _http_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    return _json(exc.status_code, str(exc.detail), headers=dict(exc.headers) if exc.headers else None)


async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
    logger.exception("unhandled error on %s %s", request.method, request.url.path)
    return _json(500, "internal server error (logged on the server)")


def install_error_handlers(app: FastAPI) -> None:
    for exc_type, status in _STATUS:

        async def handler(request: Request, exc: Exception, status: int = status) -> JSONResponse:
            headers = {"Retry-After": "1"} if status == 429 else None
            return _json(status, str(exc), headers=headers)

        app.add_exception_handler(exc_type, handler)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(Exception, _unexpected)
