"""The rollout runner's slots: a streamed rollout's slot is free before its last message is queued,
so a client that has read `done` (or a failed rollout's `error`) can start again on a full server."""

from __future__ import annotations

import threading
from typing import Any

import pytest
from server_helpers import CCDST, Trained, strict_json

import server.streaming
from agent.checkpoint import load_checkpoint
from agent.command import Command
from server.protocol import StartMessage
from server.rollouts import RolloutBusyError, RolloutRunner
from server.streaming import FrameOptions


class RecordingChannel:
    """Stands in for the socket's MessageChannel: records each message with the runner's active
    slots at the moment the rollout thread queued it."""

    def __init__(self, runner: RolloutRunner) -> None:
        self.runner = runner
        self.queued: list[tuple[dict[str, Any], int]] = []
        self.finished = threading.Event()

    def put(self, text: str) -> bool:
        self.queued.append((strict_json(text), self.runner.active))
        return True

    def put_last(self, text: str) -> bool:
        self.queued.append(({**strict_json(text), "last": True}, self.runner.active))
        return True

    def finish(self) -> None:
        self.finished.set()


@pytest.fixture
def runner() -> Any:
    runner = RolloutRunner(capacity=1, max_steps=100, frames=FrameOptions())
    yield runner
    runner.shutdown()


def stream(runner: RolloutRunner, trained: Trained) -> RecordingChannel:
    checkpoint = load_checkpoint(trained.checkpoint(CCDST))
    command = Command.for_checkpoint(checkpoint, [-6.0, 6.0], 6, 2000)
    start = StartMessage.model_validate(
        {"type": "start", "checkpoint": CCDST, "desired_return": [-6.0, 6.0], "desired_horizon": 6}
    )
    channel = RecordingChannel(runner)
    future = runner.stream(checkpoint, command, start, channel, threading.Event())  # type: ignore[arg-type]
    future.result(timeout=30)
    assert channel.finished.wait(5)
    return channel


def test_done_is_queued_after_the_slot_is_freed(runner: RolloutRunner, trained: Trained) -> None:
    queued = stream(runner, trained).queued
    types = [message["type"] for message, _ in queued]
    assert types[-1] == "done" and set(types[:-1]) == {"steps"}
    assert [message.get("last", False) for message, _ in queued] == [False] * (len(queued) - 1) + [True]
    assert [active for _, active in queued[:-1]] == [1] * (len(queued) - 1)  # steps stream in the slot
    assert queued[-1][1] == 0  # done: the slot is already free
    stream(runner, trained)  # the one slot is free for the next rollout at once


def test_a_failed_rollouts_error_is_queued_after_the_slot_is_freed(
    runner: RolloutRunner, trained: Trained, monkeypatch: pytest.MonkeyPatch
) -> None:
    def failing_rollout(*args: Any, **kwargs: Any) -> Any:
        raise RuntimeError("the environment exploded")
        yield

    monkeypatch.setattr(server.streaming, "rollout_command", failing_rollout)
    queued = stream(runner, trained).queued
    (message, active), *_ = queued
    assert len(queued) == 1 and message["code"] == "rollout_failed" and message["last"] and active == 0


def test_a_full_runner_refuses_until_its_rollout_ends(runner: RolloutRunner, trained: Trained) -> None:
    release = threading.Event()
    running = runner.submit(release.wait, 10)
    with pytest.raises(RolloutBusyError):
        stream(runner, trained)
    release.set()
    running.result(timeout=5)
    assert runner.active == 0
    assert stream(runner, trained).queued[-1][0]["type"] == "done"
