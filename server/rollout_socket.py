"""One `/ws/rollout` connection: reads client messages, runs at most one rollout, forwards its messages.

The receive loop never blocks on a rollout: the rollout runs in the runner's thread and a
forwarding task relays its messages, so a `stop` (or the client leaving) is seen while steps are
still being sent. Every bad message is answered with an `error` and the loop goes on.

No client holds a rollout slot forever: a rollout is stopped (reason "truncated") after
`max_rollout_seconds` of wall-clock time however it is paced, and a client that takes no message
for `send_timeout_seconds` (one that never reads, or reads too slowly) is dropped and its rollout
stopped; the slot is free once the rollout's thread has closed its environment, before its `done`
is sent.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from contextlib import suppress
from importlib import metadata

import anyio
from starlette.websockets import WebSocket, WebSocketDisconnect, WebSocketState

from agent.command import Command
from server.protocol import (
    ErrorCode,
    ErrorMessage,
    HelloMessage,
    Limits,
    ProtocolError,
    StartMessage,
    StopMessage,
    parse_client_message,
)
from server.registry import BrokenCheckpointError, CheckpointNotFoundError
from server.rollouts import RolloutBusyError
from server.services import Services
from server.settings import Settings
from server.streaming import MessageChannel, RolloutStop

logger = logging.getLogger(__name__)

WS_TRY_AGAIN_LATER = 1013


def server_version() -> str:
    try:
        return metadata.version("pcn-explorer")
    except metadata.PackageNotFoundError:
        return "unknown"


def server_limits(settings: Settings) -> Limits:
    """The limits this server holds commands to (the `hello` message's and GET /api/limits')."""
    return Limits(
        max_horizon=settings.max_horizon,
        max_rollout_steps=settings.max_rollout_steps,
        max_episodes=settings.max_episodes,
        max_rollout_seconds=settings.max_rollout_seconds,
    )


class RolloutSocket:
    """Serves one accepted websocket until the client disconnects."""

    def __init__(self, websocket: WebSocket, services: Services) -> None:
        self.websocket = websocket
        self.services = services
        self._stop: threading.Event | None = None
        self._channel: MessageChannel | None = None
        self._forwarder: asyncio.Task[None] | None = None
        self._time_limit: asyncio.TimerHandle | None = None

    async def serve(self) -> None:
        settings = self.services.settings
        await self._send(
            HelloMessage(server_version=server_version(), limits=server_limits(settings)).model_dump_json()
        )
        try:
            while True:
                message = await self.websocket.receive()
                if message["type"] == "websocket.disconnect":
                    break
                await self._handle(message.get("text"))
        except (WebSocketDisconnect, OSError, RuntimeError) as exc:  # sending to a client that left
            logger.debug("websocket closed: %r", exc)
        finally:
            self._abandon()

    async def _handle(self, text: str | None) -> None:
        if text is None:
            await self._error("bad_json", "expected a text frame holding a JSON object, got binary")
            return
        try:
            message = parse_client_message(text)
        except ProtocolError as exc:
            await self._error(exc.code, exc.message)
            return
        if isinstance(message, StopMessage):
            await self._stop_current()
        else:
            await self._start(message)

    async def _start(self, start: StartMessage) -> None:
        await self._stop_current()  # one rollout per connection: a new start replaces the old one
        services = self.services
        try:
            checkpoint = services.registry.cached(start.checkpoint)
            if checkpoint is None:  # not loaded yet, or its files changed: read it off the event loop
                checkpoint = await anyio.to_thread.run_sync(services.registry.load, start.checkpoint)
            command = Command.for_checkpoint(
                checkpoint, start.desired_return, start.desired_horizon, services.settings.max_horizon
            )
        except CheckpointNotFoundError as exc:
            await self._error("not_found", str(exc))
            return
        except BrokenCheckpointError as exc:
            await self._error("broken_checkpoint", str(exc))
            return
        except ValueError as exc:
            await self._error("invalid_command", str(exc))
            return
        loop = asyncio.get_running_loop()
        channel = MessageChannel(loop)
        stop = RolloutStop()
        try:
            services.runner.stream(checkpoint, command, start, channel, stop)
        except RolloutBusyError as exc:
            await self._error("busy", str(exc))
            return
        self._channel, self._stop = channel, stop
        self._time_limit = loop.call_later(services.settings.max_rollout_seconds, stop.time_out)
        self._forwarder = asyncio.create_task(self._forward(channel, stop))

    async def _forward(self, channel: MessageChannel, stop: threading.Event) -> None:
        """Relay the rollout's messages until its end marker (or until the client is gone)."""
        stalled = False
        while (text := await channel.get()) is not None:
            if channel.closed:
                continue  # drain without sending: the client left
            try:
                await self._send(text)
            except (WebSocketDisconnect, RuntimeError, OSError) as exc:  # TimeoutError is an OSError
                stop.set()
                channel.close()
                stalled = isinstance(exc, TimeoutError)
        if stalled:
            await self._drop()

    async def _stop_current(self) -> None:
        """Stop the running rollout (if any) and wait until its `done` has been sent."""
        if self._forwarder is None:
            return
        assert self._stop is not None
        self._stop.set()
        self._cancel_time_limit()
        with suppress(asyncio.CancelledError):
            await self._forwarder
        self._forwarder = self._stop = self._channel = None

    def _abandon(self) -> None:
        """The client is gone: stop the rollout without waiting to send anything."""
        self._cancel_time_limit()
        if self._stop is not None and self._channel is not None and self._forwarder is not None:
            self._stop.set()
            self._channel.close()
            self._forwarder.cancel()

    def _cancel_time_limit(self) -> None:
        if self._time_limit is not None:
            self._time_limit.cancel()
            self._time_limit = None

    async def _drop(self) -> None:
        """Close the connection of a client that stopped taking messages (best effort: a close
        frame may not get through either; uvicorn's keepalive ping then ends the connection)."""
        timeout = self.services.settings.send_timeout_seconds
        logger.warning("dropping a websocket client that took no message for %.0f s", timeout)
        with suppress(Exception):
            await asyncio.wait_for(self.websocket.close(code=WS_TRY_AGAIN_LATER), timeout)

    async def _send(self, text: str) -> None:
        """Send one message; TimeoutError if the client has not taken it within the send timeout."""
        if self.websocket.application_state == WebSocketState.CONNECTED:
            await asyncio.wait_for(self.websocket.send_text(text), self.services.settings.send_timeout_seconds)

    async def _error(self, code: ErrorCode, message: str) -> None:
        await self._send(ErrorMessage(code=code, message=message).model_dump_json())
