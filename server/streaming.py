"""Streaming one rollout from a worker thread to a websocket: messages, frames, pacing, hand-over.

`stream_rollout` runs in a rollout thread (see server/rollouts.py). It drives
`agent.rollout.rollout`, turns each step into a `step` message (and, when due, a JPEG `frame`),
and hands the serialised text to a `MessageChannel`, which the connection's event-loop task
drains into the socket. The thread checks for a stop after every environment step.
"""

from __future__ import annotations

import asyncio
import base64
import io
import json
import logging
import threading
import time
from collections import deque
from collections.abc import Generator
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from PIL import Image

from agent.checkpoint import Checkpoint
from agent.rollout import StepRecord, rollout
from server.commands import Command
from server.jsonsafe import finite_list, finite_or_none, finite_vectors
from server.protocol import DoneMessage, DoneReason, ErrorMessage, FrameMessage, StartMessage, StepMessage

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class FrameOptions:
    jpeg_quality: int = 75
    max_width: int = 600


class MessageChannel:
    """Carries serialised messages from a rollout thread to the event loop, with backpressure.

    The thread may run `capacity` messages ahead of the consumer; past that `put` waits. Once the
    channel is closed (the client left) `put` returns False at once and the thread stops.

    Waking the event loop from the thread (`call_soon_threadsafe`, a write to the loop's self-pipe
    and a GIL hand-over) cost more than the rollout itself on cheap environments, so the thread
    wakes it once per batch: when `batch` messages are pending, when the oldest has waited
    `max_delay` seconds, when asked to (`flush=True`, e.g. the first step), and before anything
    that blocks the thread (pacing, backpressure, the end of the stream).
    """

    _END = object()

    def __init__(
        self, loop: asyncio.AbstractEventLoop, capacity: int = 64, batch: int = 32, max_delay: float = 0.02
    ) -> None:
        self._loop = loop
        self._batch = min(batch, capacity)
        self._max_delay = max_delay
        self._items: deque[Any] = deque()
        self._oldest = 0.0
        self._lock = threading.Lock()
        self._waiter: asyncio.Future[None] | None = None
        self._credits = threading.Semaphore(capacity)
        self._closed = threading.Event()

    def put(self, text: str, flush: bool = False) -> bool:
        """Queue one message (worker thread); False if the channel is closed."""
        if not self._credits.acquire(blocking=False):
            self.flush()  # let the consumer drain before waiting for it
            while not self._credits.acquire(timeout=0.05):
                if self._closed.is_set():
                    return False
        return not self._closed.is_set() and self._push(text, flush)

    def finish(self) -> None:
        """Mark the end of the stream (worker thread)."""
        self._push(self._END, flush=True)

    def flush(self) -> bool:
        """Wake the consumer if messages are pending (worker thread, before it blocks)."""
        return self._push(None, flush=True)

    def _push(self, item: Any, flush: bool) -> bool:
        now = time.monotonic()
        with self._lock:
            if item is not None:
                if not self._items:
                    self._oldest = now
                self._items.append(item)
            due = flush or len(self._items) >= self._batch or now - self._oldest >= self._max_delay
            if not (due and self._items and self._waiter is not None):
                return True
            waiter, self._waiter = self._waiter, None
        try:
            self._loop.call_soon_threadsafe(_wake, waiter)
        except RuntimeError:  # the event loop is closed
            self._closed.set()
            return False
        return True

    async def get(self) -> str | None:
        """The next message, or None at the end of the stream (event loop)."""
        while True:
            with self._lock:
                if self._items:
                    item = self._items.popleft()
                    break
                waiter = self._waiter = self._loop.create_future()
            await waiter
        self._credits.release()
        return None if item is self._END else item

    def close(self) -> None:
        self._closed.set()

    @property
    def closed(self) -> bool:
        return self._closed.is_set()


def _wake(waiter: asyncio.Future[None]) -> None:
    if not waiter.done():
        waiter.set_result(None)


class _FrameSchedule:
    """Decides which steps get a frame: every n-th, at most fps a second (if given), and always the last."""

    def __init__(self, every: int, fps: float | None) -> None:
        self.every = every
        self.interval = 0.0 if fps is None else 1.0 / fps
        self.last_sent = -float("inf")

    def due(self, t: int, last: bool) -> bool:
        now = time.monotonic()
        if last or (t % self.every == 0 and now - self.last_sent >= self.interval):
            self.last_sent = now
            return True
        return False


class _Pacer:
    """Holds the stream to at most `fps` steps a second (None: no pacing), waking up at once on stop."""

    def __init__(self, fps: float | None) -> None:
        self.interval = 0.0 if fps is None else 1.0 / fps
        self.next_step = time.monotonic()

    def wait(self, stop: threading.Event, channel: MessageChannel) -> bool:
        """Wait until the next step is due; True if stop was requested (before or while waiting)."""
        if not self.interval:
            return stop.is_set()
        channel.flush()  # what was sent so far must not wait for the pause to end
        self.next_step += self.interval
        return stop.wait(max(0.0, self.next_step - time.monotonic()))


def encode_frame(t: int, frame: np.ndarray, options: FrameOptions) -> FrameMessage:
    """An rgb_array render as a base64 JPEG message, downscaled to the configured width."""
    image = Image.fromarray(np.ascontiguousarray(frame[..., :3], dtype=np.uint8))
    if image.width > options.max_width:
        height = max(1, round(image.height * options.max_width / image.width))
        image = image.resize((options.max_width, height), Image.Resampling.BILINEAR)
    buffer = io.BytesIO()
    image.save(buffer, format="JPEG", quality=options.jpeg_quality)
    data = base64.b64encode(buffer.getvalue()).decode("ascii")
    return FrameMessage(t=t, width=image.width, height=image.height, data=data)


def step_fields(record: StepRecord) -> dict[str, Any]:
    """The fields of a record's StepMessage, JSON-safe (non-finite values as None)."""
    observation, action, reward, accrued, desired = finite_vectors(
        record.observation, record.action, record.reward, record.accrued_return, record.desired_return
    )
    return {
        "type": "step",
        "t": record.t,
        "observation": observation,
        "action": action,
        "reward": reward,
        "accrued_return": accrued,
        "desired_return": desired,
        "desired_horizon": finite_or_none(record.desired_horizon),
        "terminated": record.terminated,
        "truncated": record.truncated,
    }


def step_message(record: StepRecord) -> StepMessage:
    return StepMessage.model_validate(step_fields(record))


# allow_nan=False: a non-finite value that slipped through raises instead of writing `NaN`.
_step_encoder = json.JSONEncoder(separators=(",", ":"), allow_nan=False)


def step_json(record: StepRecord) -> str:
    """The JSON of `step_message(record)` (the same values; a test holds it to that) without
    building and validating the model: this runs once per streamed step, and the model's
    construction cost as much as a third of a cheap environment's step."""
    return _step_encoder.encode(step_fields(record))


def stream_rollout(
    checkpoint: Checkpoint,
    command: Command,
    start: StartMessage,
    channel: MessageChannel,
    stop: threading.Event,
    max_steps: int,
    frames: FrameOptions,
) -> None:
    """Worker thread: stream one rollout's step, frame and done messages into `channel`."""
    try:
        achieved, length, reason = _stream_steps(checkpoint, command, start, channel, stop, max_steps, frames)
        done = DoneMessage(
            checkpoint=start.checkpoint,
            seed=start.seed,
            desired_return=finite_list(command.desired_return),
            desired_horizon=command.desired_horizon,
            achieved_return=finite_list(achieved),
            length=length,
            reason=reason,
        )
        channel.put(done.model_dump_json())
    except Exception as exc:
        logger.exception("rollout of %s failed", start.checkpoint)
        error = ErrorMessage(code="rollout_failed", message=f"the rollout failed: {type(exc).__name__}: {exc}")
        channel.put(error.model_dump_json())
    finally:
        channel.finish()


def _stream_steps(
    checkpoint: Checkpoint,
    command: Command,
    start: StartMessage,
    channel: MessageChannel,
    stop: threading.Event,
    max_steps: int,
    frames: FrameOptions,
) -> tuple[np.ndarray, int, DoneReason]:
    """Run the episode, sending as it goes; returns (achieved return, length, reason)."""
    env = checkpoint.make_env(render_mode="rgb_array" if start.frames else None)
    # Frames are rendered here, only on the steps that get one: rendering every step (rollout's
    # render=True) would cost a few milliseconds per step that a frame_every > 1 client never sees.
    schedule = _FrameSchedule(start.frame_every, start.frame_fps) if start.frames else None
    pacer = _Pacer(start.fps)
    achieved, length = np.zeros(checkpoint.policy.reward_dim), 0
    # rollout() is a generator; closing it early (stop, disconnect) is what ends the episode.
    steps = cast(
        Generator[StepRecord, None, None],
        rollout(
            checkpoint.policy,
            env,
            command.desired_return,
            command.desired_horizon,
            seed=start.seed,
            max_steps=max_steps,
        ),
    )
    try:
        for record in steps:
            achieved, length = record.accrued_return, record.t + 1
            if not channel.put(step_json(record), flush=record.t == 0):
                return achieved, length, "stopped"
            if schedule is not None and schedule.due(record.t, record.done):
                frame = encode_frame(record.t, np.asarray(env.render()), frames)
                channel.put(frame.model_dump_json(), flush=True)  # a frame is worth showing at once
            if record.done:
                return achieved, length, "terminated" if record.terminated else "truncated"
            if pacer.wait(stop, channel):
                return achieved, length, "stopped"
    finally:
        steps.close()
        env.close()
    return achieved, length, "truncated"
