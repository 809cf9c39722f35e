"""Running conditioned rollouts for the server: off the event loop, bounded, stoppable.

Every rollout goes through `agent.rollout.rollout` (the generator evaluation uses too), in a
worker thread of the runner's own pool, with a fresh environment each. The number at once is
bounded by `max_concurrent_rollouts`: past it, `RolloutBusyError` (HTTP 429, websocket "busy") rather
than a queue, so a client learns at once that it has to wait. A slot is freed when its thread
has finished and closed its environment, which a stop request or a disconnect triggers within
one environment step; a streamed rollout's `done` is queued only after that.

A streamed rollout (server/streaming.py) hands its messages, already serialised, to a
`MessageChannel`, which lets the thread run a bounded number of messages ahead of the socket, so a
slow client slows its own rollout instead of filling the server's memory.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
import torch

from agent.checkpoint import Checkpoint
from agent.command import Command
from agent.evaluation import run_episode
from server.protocol import StartMessage
from server.streaming import FrameOptions, MessageChannel, stream_rollout

logger = logging.getLogger(__name__)

T = TypeVar("T")


class RolloutBusyError(RuntimeError):
    """Every rollout slot is taken."""


class RolloutFailedError(RuntimeError):
    """The environment or policy raised during a rollout (the checkpoint's environment cannot be
    built here, say): 409, as the websocket's `rollout_failed`, not a 500."""


@dataclass(frozen=True)
class EpisodeResult:
    seed: int | None
    achieved_return: np.ndarray
    length: int


class RolloutRunner:
    """A fixed pool of rollout threads and the slots that bound them."""

    def __init__(self, capacity: int, max_steps: int, frames: FrameOptions, torch_threads: int = 1) -> None:
        self.capacity = capacity
        self.max_steps = max_steps
        self.frames = frames
        # torch's thread count is set per thread: a pool thread must not fall back to one per core.
        self._executor = ThreadPoolExecutor(
            max_workers=capacity,
            thread_name_prefix="rollout",
            initializer=torch.set_num_threads,
            initargs=(torch_threads,),
        )
        self._lock = threading.Lock()
        self._active = 0

    @property
    def active(self) -> int:
        with self._lock:
            return self._active

    def _acquire(self) -> None:
        with self._lock:
            if self._active >= self.capacity:
                raise RolloutBusyError(f"all {self.capacity} rollout slots are in use; try again shortly")
            self._active += 1

    def _release(self) -> None:
        with self._lock:
            self._active -= 1

    def _submit(self, work: Callable[..., T], *args: Any, then: Callable[[T], object] | None = None) -> Future[T]:
        """Take a slot (or raise RolloutBusyError) and run `work` in the pool; the slot is freed when it
        returns, before `then(result)` runs (in the same thread) and before the future completes."""
        self._acquire()

        def guarded() -> T:
            try:
                result = work(*args)
            finally:
                self._release()
            if then is not None:
                then(result)
            return result

        try:
            return self._executor.submit(guarded)
        except RuntimeError:  # the pool is shut down
            self._release()
            raise RolloutBusyError("the server is shutting down") from None

    def submit(self, work: Callable[..., T], *args: Any) -> Future[T]:
        """Start `work(*args)` in a rollout slot (RolloutBusyError when none is free) and return
        its future, for work that hands over results as it goes (the outcome map's cells)."""
        return self._submit(work, *args)

    async def call(
        self,
        work: Callable[..., T],
        *args: Any,
        failure: str = "the rollout failed",
        passes: tuple[type[Exception], ...] = (),
    ) -> T:
        """Run `work(*args)` in a rollout slot and return its result: RolloutBusyError when no slot
        is free; an exception of `passes` as it is; any other (the environment or policy raised) is
        logged and becomes RolloutFailedError("<failure>: ..."), the REST answer to a failed rollout."""
        expected: tuple[type[Exception], ...] = (RolloutBusyError, *passes)
        try:
            return await asyncio.wrap_future(self._submit(work, *args))
        except expected:
            raise
        except Exception as exc:
            logger.exception("%s", failure)
            raise RolloutFailedError(f"{failure}: {type(exc).__name__}: {exc}") from None

    async def episodes(
        self, checkpoint: Checkpoint, command: Command, seed: int | None, count: int
    ) -> list[EpisodeResult]:
        """Run `count` episodes with seeds seed, seed + 1, ... (as `pcn eval` does)."""
        return await self.call(run_episodes, checkpoint, command, seed, count, self.max_steps)

    def stream(
        self,
        checkpoint: Checkpoint,
        command: Command,
        start: StartMessage,
        channel: MessageChannel,
        stop: threading.Event,
    ) -> Future[str]:
        """Start streaming one rollout into `channel`; raises RolloutBusyError. `stop` ends it.

        The rollout's last message (`done`, or the `error` of a failed rollout) is queued after its
        slot is freed: a client that has read it may start the next rollout at once, even on a
        server with one slot. It is queued without waiting for room (`put_last`), so a thread no
        longer counted in a slot never waits on a client that stopped reading."""
        work = (checkpoint, command, start, channel, stop, self.max_steps, self.frames)
        future = self._submit(stream_rollout, *work, then=channel.put_last)
        future.add_done_callback(lambda _: channel.finish())  # the end marker, whatever happened
        return future

    def shutdown(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)


def run_episodes(
    checkpoint: Checkpoint, command: Command, seed: int | None, count: int, max_steps: int
) -> list[EpisodeResult]:
    """`count` whole episodes through the evaluator `pcn eval` uses, seeds seed, seed + 1, ..."""
    env = checkpoint.make_env()
    results = []
    try:
        for k in range(count):
            episode_seed = None if seed is None else seed + k
            achieved, length = run_episode(
                checkpoint.policy, env, command.desired_return, command.desired_horizon, episode_seed, max_steps
            )
            results.append(EpisodeResult(episode_seed, achieved, length))
    finally:
        env.close()
    return results
