"""The rollout thread's hand-over to the event loop: order, batching, backpressure, closing."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections.abc import Coroutine
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

import numpy as np
from server_helpers import LANDER, Trained

from agent.checkpoint import load_checkpoint
from agent.rollout import StepRecord, rollout
from server.protocol import StepMessage
from server.streaming import MessageChannel, step_json, step_message

T = TypeVar("T")


async def _drain(channel: MessageChannel) -> list[str]:
    received = []
    while (item := await channel.get()) is not None:
        received.append(item)
    return received


def run_in_fresh_loop(coroutine: Coroutine[Any, Any, T]) -> T:
    """asyncio.run on a thread of its own: an earlier test (Playwright's sync API, in the full suite)
    may leave an event loop running on the main thread, where asyncio.run refuses to start."""
    with ThreadPoolExecutor(max_workers=1) as pool:
        return pool.submit(asyncio.run, coroutine).result()


def test_delivers_everything_in_order_then_ends() -> None:
    async def main() -> list[str]:
        channel = MessageChannel(asyncio.get_running_loop(), capacity=8, batch=3)

        def produce() -> None:
            for i in range(100):
                assert channel.put(str(i), flush=i == 0)
            channel.finish()

        thread = threading.Thread(target=produce)
        thread.start()
        received = await _drain(channel)
        thread.join()
        return received

    assert run_in_fresh_loop(main()) == [str(i) for i in range(100)]


def test_a_slow_consumer_holds_the_producer_back() -> None:
    async def main() -> tuple[int, list[str]]:
        channel = MessageChannel(asyncio.get_running_loop(), capacity=4, batch=2)
        produced = 0

        def produce() -> None:
            nonlocal produced
            for i in range(20):
                channel.put(str(i))
                produced += 1
            channel.finish()

        thread = threading.Thread(target=produce)
        thread.start()
        await asyncio.sleep(0.2)
        ahead = produced  # nothing consumed yet: the producer is at most `capacity` ahead
        received = await _drain(channel)
        thread.join()
        return ahead, received

    ahead, received = run_in_fresh_loop(main())
    assert ahead == 4 and received == [str(i) for i in range(20)]


def test_a_pending_message_is_delivered_within_max_delay() -> None:
    async def main() -> float:
        channel = MessageChannel(asyncio.get_running_loop(), batch=100, max_delay=0.05)
        getter = asyncio.ensure_future(channel.get())
        await asyncio.sleep(0)
        started = time.monotonic()
        threading.Thread(target=lambda: (channel.put("a"), time.sleep(0.06), channel.put("b"))).start()
        assert await getter == "a"
        return time.monotonic() - started

    # "a" is held back (no flush, batch not full) until a put finds it older than max_delay.
    assert 0.05 <= run_in_fresh_loop(main()) < 0.5


def test_closing_releases_a_blocked_producer() -> None:
    async def main() -> bool:
        channel = MessageChannel(asyncio.get_running_loop(), capacity=1)
        assert channel.put("fills the only slot")
        result: list[bool] = []
        thread = threading.Thread(target=lambda: result.append(channel.put("blocked")))
        thread.start()
        await asyncio.sleep(0.1)
        channel.close()
        thread.join(timeout=1)
        return result == [False] and not thread.is_alive()

    assert run_in_fresh_loop(main())


def test_step_json_is_the_models_serialisation(trained: Trained) -> None:
    checkpoint = load_checkpoint(trained.checkpoint(LANDER))
    env = checkpoint.make_env()
    records = list(rollout(checkpoint.policy, env, np.array([0.0, 50.0, -5.0, -5.0]), 200, seed=1))
    for record in records:
        fast, model = step_json(record), step_message(record)
        assert json.loads(fast) == json.loads(model.model_dump_json())  # floats spelled alike or not (1e-06, 1e-6)
        assert StepMessage.model_validate_json(fast) == model


def test_step_messages_never_carry_non_finite_values() -> None:
    record = StepRecord(
        t=3,
        observation=np.array([np.nan, 1.0], np.float32),
        action=np.array([0.5]),
        reward=np.array([np.inf, 0.0]),
        accrued_return=np.array([-np.inf, 2.0]),
        desired_return=np.zeros(2),
        desired_horizon=float("nan"),
        terminated=False,
        truncated=True,
    )
    text = step_message(record).model_dump_json()
    assert json.loads(step_json(record)) == json.loads(text)  # the streaming fast path is the model's JSON
    assert "NaN" not in text and "Infinity" not in text
    message = StepMessage.model_validate_json(text)
    assert message.observation == [None, 1.0] and message.reward == [None, 0.0]
    assert message.accrued_return == [None, 2.0] and message.desired_horizon is None
