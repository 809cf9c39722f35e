"""Streaming one rollout from a worker thread to a websocket: messages, frames, pacing, hand-over.

`stream_rollout` runs in a rollout thread (see server/rollouts.py). It drives
`agent.rollout.rollout`, batches the steps into `steps` messages (and, when due, renders a JPEG
`frame`), and hands the serialised text to a `MessageChannel`, which the connection's event-loop
task drains into the socket. The thread checks for a stop after every environment step; a
`RolloutStop` timed out by the server's wall-clock limit ends the episode as "truncated".
"""

from __future__ import annotations

import asyncio
import base64
import io
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
import orjson
from PIL import Image

from agent.checkpoint import Checkpoint
from agent.command import Command
from agent.rollout import StepRecord, rollout_command
from server.jsonsafe import finite_list, finite_or_none, finite_vectors
from server.protocol import (
    MAX_STEP_DELAY,
    MAX_STEPS_PER_MESSAGE,
    DoneMessage,
    DoneReason,
    ErrorMessage,
    FrameMessage,
    StartMessage,
    Step,
)

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class FrameOptions:
    jpeg_quality: int = 75
    max_width: int = 600


class MessageChannel:
    """Carries serialised messages from a rollout thread to the event loop, with backpressure.

    The thread may run `capacity` messages ahead of the consumer; past that `put` waits. Once the
    channel is closed (the client left) `put` returns False at once and the thread stops. A put
    wakes the consumer only if it is waiting: steps are batched into messages before they get here
    (`StepBatch`), so there is one wake-up per batch, not per environment step.
    """

    _END = object()

    def __init__(self, loop: asyncio.AbstractEventLoop, capacity: int = 16) -> None:
        self._loop = loop
        self._items: deque[Any] = deque()
        self._lock = threading.Lock()
        self._waiter: asyncio.Future[None] | None = None
        self._credits = threading.Semaphore(capacity)
        self._closed = threading.Event()

    def put(self, text: str) -> bool:
        """Queue one message (worker thread); False if the channel is closed."""
        while not self._credits.acquire(timeout=0.05):
            if self._closed.is_set():
                return False
        return not self._closed.is_set() and self._push(text)

    def put_last(self, text: str) -> bool:
        """Queue the stream's last message (worker thread) without waiting for room: the thread that
        sends it has already given up its rollout slot and must not then wait on a client that does
        not read. One message past `capacity`, at most; False if the channel is closed."""
        return not self._closed.is_set() and self._push(text)

    def finish(self) -> None:
        """Mark the end of the stream (worker thread)."""
        self._push(self._END)

    def _push(self, item: Any) -> bool:
        with self._lock:
            self._items.append(item)
            if self._waiter is None:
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


class RolloutStop(threading.Event):
    """A rollout's stop request. `time_out()` is the server's wall-clock limit asking: the episode
    then ends with reason "truncated" (a limit reached), not "stopped" (the client's request)."""

    timed_out = False

    def time_out(self) -> None:
        self.timed_out = True
        self.set()


def _stop_reason(stop: threading.Event) -> DoneReason:
    return "truncated" if getattr(stop, "timed_out", False) else "stopped"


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

    def wait(self, stop: threading.Event) -> bool:
        """Wait until the next step is due; True if stop was requested (before or while waiting)."""
        if not self.interval:
            return stop.is_set()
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
    """The fields of a record's `Step`, JSON-safe (non-finite values as None)."""
    observation, action, reward, accrued, desired = finite_vectors(
        record.observation, record.action, record.reward, record.accrued_return, record.desired_return
    )
    return {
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


def step_model(record: StepRecord) -> Step:
    return Step.model_validate(step_fields(record))


def step_json(record: StepRecord) -> str:
    """The JSON of `step_model(record)` (the same values; a test holds it to that) without
    building and validating the model. This runs once per streamed step: the model's construction,
    and then the standard library's float formatting, each cost a tenth of a lander's step; orjson
    writes the vectors straight from numpy (non-finite values as null, as `JsonFloat` does)."""
    return orjson.dumps(
        {
            "t": int(record.t),
            "observation": np.asarray(record.observation, np.float64).ravel(),
            "action": np.asarray(record.action, np.float64).ravel(),
            "reward": np.asarray(record.reward, np.float64).ravel(),
            "accrued_return": np.asarray(record.accrued_return, np.float64).ravel(),
            "desired_return": np.asarray(record.desired_return, np.float64).ravel(),
            "desired_horizon": finite_or_none(record.desired_horizon),
            "terminated": bool(record.terminated),
            "truncated": bool(record.truncated),
        },
        option=orjson.OPT_SERIALIZE_NUMPY,
    ).decode()


def steps_json(steps: list[str]) -> str:
    """A `steps` message from already encoded steps (the JSON of `StepsMessage(steps=...)`)."""
    return '{"type":"steps","steps":[' + ",".join(steps) + "]}"


class StepBatch:
    """Encoded steps waiting to share one `steps` message (worker thread).

    `add` returns the message to send when the batch is due: the rollout's first step at once,
    then whenever `size` steps are pending or the oldest has waited `max_delay` seconds; `take`
    empties it early (before a frame, a paced pause or the end of the episode).
    """

    def __init__(self, size: int = MAX_STEPS_PER_MESSAGE, max_delay: float = MAX_STEP_DELAY) -> None:
        self.size = size
        self.max_delay = max_delay
        self._steps: list[str] = []
        self._oldest = 0.0
        self._sent_any = False

    def add(self, step: str) -> str | None:
        now = time.monotonic()
        if not self._steps:
            self._oldest = now
        self._steps.append(step)
        if not self._sent_any or len(self._steps) >= self.size or now - self._oldest >= self.max_delay:
            return self.take()
        return None

    def take(self) -> str | None:
        """The pending steps as one message (None if there are none)."""
        if not self._steps:
            return None
        message, self._steps, self._sent_any = steps_json(self._steps), [], True
        return message


def stream_rollout(
    checkpoint: Checkpoint,
    command: Command,
    start: StartMessage,
    channel: MessageChannel,
    stop: threading.Event,
    max_steps: int,
    frames: FrameOptions,
) -> str:
    """Worker thread: stream one rollout's step and frame messages into `channel`; returns its last
    message, `done` (or `error` if the rollout failed), for the caller to queue once the rollout's
    slot is free (RolloutRunner.stream), then the channel's end marker."""
    try:
        achieved, length, reason = _stream_steps(checkpoint, command, start, channel, stop, max_steps, frames)
        done = DoneMessage(
            checkpoint=start.checkpoint,
            seed=start.seed,
            desired_return=finite_list(start.desired_return),  # as asked, not its float32 copy
            desired_horizon=command.desired_horizon,
            achieved_return=finite_list(achieved),
            length=length,
            reason=reason,
        )
        return done.model_dump_json()
    except Exception as exc:
        logger.exception("rollout of %s failed", start.checkpoint)
        error = ErrorMessage(code="rollout_failed", message=f"the rollout failed: {type(exc).__name__}: {exc}")
        return error.model_dump_json()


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
    steps = rollout_command(checkpoint.policy, env, command, seed=start.seed, max_steps=max_steps)
    batch = StepBatch()

    def send_pending() -> bool:
        message = batch.take()
        return message is None or channel.put(message)

    try:
        for record in steps:
            achieved, length = record.accrued_return, record.t + 1
            message = batch.add(step_json(record))
            if message is not None and not channel.put(message):
                return achieved, length, "stopped"
            if schedule is not None and schedule.due(record.t, record.done):
                frame = encode_frame(record.t, np.asarray(env.render()), frames)
                if not (send_pending() and channel.put(frame.model_dump_json())):
                    return achieved, length, "stopped"
            if record.done:
                send_pending()
                return achieved, length, "terminated" if record.terminated else "truncated"
            if pacer.interval and not send_pending():  # what was streamed must not wait for the pause
                return achieved, length, "stopped"
            if pacer.wait(stop):
                send_pending()
                return achieved, length, _stop_reason(stop)
    finally:
        steps.close()
        env.close()
    return achieved, length, "truncated"
