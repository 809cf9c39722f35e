"""The rollout thread's hand-over to the event loop (order, backpressure, closing) and the batching
of steps into `steps` messages."""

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
from server.protocol import Step, StepsMessage
from server.streaming import MessageChannel, StepBatch, step_json, step_model, steps_json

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
        channel = MessageChannel(asyncio.get_running_loop(), capacity=8)

        def produce() -> None:
            for i in range(100):
                assert channel.put(str(i))
            channel.finish()

        thread = threading.Thread(target=produce)
        thread.start()
        received = await _drain(channel)
        thread.join()
        return received

    assert run_in_fresh_loop(main()) == [str(i) for i in range(100)]


def test_a_slow_consumer_holds_the_producer_back() -> None:
    async def main() -> tuple[int, list[str]]:
        channel = MessageChannel(asyncio.get_running_loop(), capacity=4)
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


def test_the_last_message_does_not_wait_for_room() -> None:
    async def main() -> list[str | None]:
        channel = MessageChannel(asyncio.get_running_loop(), capacity=1)
        assert channel.put("fills the only slot")
        started = time.monotonic()
        assert channel.put_last("done")  # a put would wait here until the consumer took one
        assert time.monotonic() - started < 0.05
        channel.finish()
        received = [await channel.get() for _ in range(3)]
        channel.close()
        assert not channel.put_last("after the client left")
        return received

    assert run_in_fresh_loop(main()) == ["fills the only slot", "done", None]


def test_step_json_is_the_models_serialisation(trained: Trained) -> None:
    checkpoint = load_checkpoint(trained.checkpoint(LANDER))
    env = checkpoint.make_env()
    records = list(rollout(checkpoint.policy, env, np.array([0.0, 50.0, -5.0, -5.0]), 200, seed=1))
    for record in records:
        fast, model = step_json(record), step_model(record)
        assert json.loads(fast) == json.loads(model.model_dump_json())  # floats spelled alike or not (1e-06, 1e-6)
        assert Step.model_validate_json(fast) == model
    encoded = [step_json(record) for record in records[:5]]
    message = StepsMessage.model_validate_json(steps_json(encoded))
    assert message.steps == [step_model(record) for record in records[:5]]
    assert json.loads(steps_json(encoded)) == json.loads(message.model_dump_json())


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
    text = step_model(record).model_dump_json()
    assert json.loads(step_json(record)) == json.loads(text)  # the streaming fast path is the model's JSON
    assert "NaN" not in text and "Infinity" not in text
    message = Step.model_validate_json(text)
    assert message.observation == [None, 1.0] and message.reward == [None, 0.0]
    assert message.accrued_return == [None, 2.0] and message.desired_horizon is None


def test_the_first_step_goes_alone_then_steps_share_messages(monkeypatch: Any) -> None:
    clock = [100.0]
    monkeypatch.setattr(time, "monotonic", lambda: clock[0])
    batch = StepBatch(size=3, max_delay=0.02)
    sent = [batch.add(f'{{"t":{t}}}') for t in range(7)]
    assert [json.loads(m)["steps"] if m else None for m in sent] == [
        [{"t": 0}],  # the first step at once: the page shows something within a step
        None,
        None,
        [{"t": 1}, {"t": 2}, {"t": 3}],  # full
        None,
        None,
        [{"t": 4}, {"t": 5}, {"t": 6}],
    ]
    assert batch.add('{"t":7}') is None
    clock[0] += 0.019
    assert batch.add('{"t":8}') is None  # the oldest has waited 19 ms
    clock[0] += 0.002
    assert json.loads(batch.add('{"t":9}') or "")["steps"] == [{"t": 7}, {"t": 8}, {"t": 9}]
    assert batch.add('{"t":10}') is None
    clock[0] += 0.021  # two pending, not full, but the older has waited past max_delay
    assert json.loads(batch.add('{"t":11}') or "")["steps"] == [{"t": 10}, {"t": 11}]
    assert batch.add('{"t":12}') is None
    assert json.loads(batch.take() or "")["steps"] == [{"t": 12}]  # taken early: before a frame or the end
    assert batch.take() is None
