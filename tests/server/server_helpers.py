"""Helpers shared by the server tests (a module name of its own: tests/ has no packages)."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from fastapi.testclient import TestClient

CCDST = "ccdst-tiny"
LANDER = "lander-tiny"

AppFactory = Callable[..., "TestClient"]
"""make_client(**settings overrides) -> an entered TestClient."""


@dataclass(frozen=True)
class Trained:
    """The session's trained checkpoints (read-only: copy them before changing anything)."""

    checkpoints_dir: Path
    store_path: Path

    def checkpoint(self, name: str) -> Path:
        return self.checkpoints_dir / name


def strict_json(text: str) -> Any:
    """Parse JSON as a browser would: NaN and Infinity are not JSON."""

    def refuse(constant: str) -> None:
        raise AssertionError(f"non-JSON constant {constant} in the response")

    return json.loads(text, parse_constant=refuse)


def steps_of(messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The steps of a rollout's `steps` messages, in the order they arrived."""
    return [step for message in messages if message["type"] == "steps" for step in message["steps"]]


def receive_until(ws: Any, *types: str, limit: int = 10_000) -> list[dict[str, Any]]:
    """Websocket messages up to and including the first whose type is in `types`."""
    messages = []
    for _ in range(limit):
        message = strict_json(ws.receive_text())
        messages.append(message)
        if message["type"] in types:
            return messages
    raise AssertionError(f"no {types} message within {limit} messages")
