"""The rollout websocket: streamed episodes match `pcn eval`, stop and disconnect free the slot,
every bad message gets an error and the connection stays usable."""

from __future__ import annotations

import base64
import io
import json
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest
from fastapi.testclient import TestClient
from PIL import Image
from server_helpers import CCDST, LANDER, AppFactory, Trained, receive_until, steps_of, strict_json

import server.streaming
from agent.cli import evaluate_checkpoint
from server.protocol import PROTOCOL_VERSION, describe_protocol


def start(
    checkpoint: str = CCDST, desired_return: list[float] | None = None, desired_horizon: int = 6, **options: Any
) -> str:
    return json.dumps(
        {
            "type": "start",
            "checkpoint": checkpoint,
            "desired_return": desired_return or [-6.0, 6.0],
            "desired_horizon": desired_horizon,
            **options,
        }
    )


@contextmanager
def connect(client: TestClient, path: str = "/ws/rollout", **kwargs: Any) -> Iterator[Any]:
    """A websocket session past its hello (leaving the block disconnects, as a browser tab closing)."""
    with client.websocket_connect(path, **kwargs) as ws:
        hello = strict_json(ws.receive_text())
        assert hello["type"] == "hello", hello
        yield ws


def wait_for_free_slots(client: TestClient, timeout: float = 2.0) -> float:
    """Seconds until no rollout is active (fails after `timeout`)."""
    started = time.monotonic()
    while client.get("/api/health").json()["rollouts"]["active"]:
        assert time.monotonic() - started < timeout, "the rollout slot was not freed"
        time.sleep(0.01)
    return time.monotonic() - started


def assert_message_shapes(messages: list[dict[str, Any]]) -> None:
    """Every server message carries exactly the fields the protocol describes."""
    description = describe_protocol()
    fields, step_fields = description["server"], set(description["records"]["step"])
    for message in messages:
        assert set(message) == {"type", *fields[message["type"]]}, message["type"]
        if message["type"] == "steps":
            assert all(set(step) == step_fields for step in message["steps"])


def test_hello_names_the_protocol_version(client: TestClient) -> None:
    with client.websocket_connect("/ws/rollout") as ws:
        hello = strict_json(ws.receive_text())
    assert hello["type"] == "hello" and hello["protocol_version"] == PROTOCOL_VERSION
    assert hello["limits"]["max_horizon"] == 2000 and hello["limits"]["max_rollout_steps"] == 5000
    assert_message_shapes([hello])


def test_the_limits_come_from_the_servers_settings(make_client: AppFactory) -> None:
    client = make_client(max_horizon=7, max_rollout_steps=40, max_episodes=3)
    limits = strict_json(client.get("/api/limits").text)
    with client.websocket_connect("/ws/rollout") as ws:
        hello = strict_json(ws.receive_text())
        assert hello["limits"] == limits
        assert limits["max_horizon"] == 7 and limits["max_rollout_steps"] == 40 and limits["max_episodes"] == 3
        assert limits["max_abs_return"] == 1e9 and limits["max_seed"] == 2**31 - 1
        ws.send_text(start(desired_horizon=8))  # one past the horizon the hello announced
        error = strict_json(ws.receive_text())
    assert error["code"] == "invalid_command" and "maximum of 7" in error["message"]


@pytest.mark.parametrize("name", [CCDST, LANDER])
def test_streamed_episodes_match_pcn_eval(client: TestClient, trained: Trained, name: str) -> None:
    evaluated = evaluate_checkpoint(trained.checkpoint(name), episodes=1, seed=3)["points"]
    with connect(client) as ws:
        for point in evaluated:
            ws.send_text(start(name, point["desired_return"], int(point["desired_horizon"]), seed=3))
            messages = receive_until(ws, "done", "error")
            done, steps = messages[-1], steps_of(messages)
            assert done["type"] == "done", done
            assert done["achieved_return"] == pytest.approx(point["achieved_return"], abs=1e-6)
            assert done["desired_return"] == point["desired_return"]
            assert done["length"] == len(steps) and [s["t"] for s in steps] == list(range(len(steps)))
            assert steps[-1]["accrued_return"] == done["achieved_return"]
            assert steps[-1]["terminated"] or steps[-1]["truncated"]
            assert done["reason"] == ("terminated" if steps[-1]["terminated"] else "truncated")
            assert_message_shapes(messages)


def test_step_messages_count_the_command_down(client: TestClient) -> None:
    with connect(client) as ws:
        ws.send_text(start(desired_return=[-6.0, 6.0], desired_horizon=6))
        steps = steps_of(receive_until(ws, "done"))
        assert [s["desired_horizon"] for s in steps[:3]] == [5.0, 4.0, 3.0]
        assert steps[0]["desired_return"][0] == pytest.approx(-6.0 - steps[0]["reward"][0])
        assert len(steps[0]["action"]) == 1 and 0.0 <= steps[0]["action"][0] <= 1.0
        assert len(steps[0]["observation"]) == 2


def _frames(messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [m for m in messages if m["type"] == "frame"]


def test_frames_are_jpeg_after_their_step(client: TestClient) -> None:
    with connect(client) as ws:
        ws.send_text(start(frames=True))
        messages = receive_until(ws, "done")
        frames = _frames(messages)
        steps = steps_of(messages)
        assert [f["t"] for f in frames] == [s["t"] for s in steps]
        for frame in frames:  # each frame right after the message holding its step
            before = messages[messages.index(frame) - 1]
            assert before["type"] == "steps" and before["steps"][-1]["t"] == frame["t"]
        image = Image.open(io.BytesIO(base64.b64decode(frames[0]["data"])))
        assert image.format == "JPEG" and image.size == (frames[0]["width"], frames[0]["height"]) == (400, 400)
        assert_message_shapes(messages)


def test_frame_rate_is_the_clients_choice(make_client: AppFactory) -> None:
    client = make_client(max_frame_width=100)
    with connect(client) as ws:
        ws.send_text(start(frames=True, frame_every=2))
        messages = receive_until(ws, "done")
        last_t = messages[-1]["length"] - 1
        assert [f["t"] for f in _frames(messages)] == sorted({*range(0, last_t + 1, 2), last_t})
        assert (_frames(messages)[0]["width"], _frames(messages)[0]["height"]) == (100, 100)
        ws.send_text(start(frames=True, frame_fps=0.1))  # one frame per 10 s: the first and the last
        assert [f["t"] for f in _frames(receive_until(ws, "done"))] == [0, last_t]
        ws.send_text(start(frames=False))
        assert _frames(receive_until(ws, "done")) == []


def active_rollouts(client: TestClient) -> int:
    return int(client.get("/api/health").json()["rollouts"]["active"])


def test_stop_ends_the_rollout_within_a_step(make_client: AppFactory) -> None:
    client = make_client(max_concurrent_rollouts=1)
    with connect(client) as ws:
        ws.send_text(start(fps=4))  # paced: the whole episode would take over a second
        first = strict_json(ws.receive_text())
        assert first["type"] == "steps" and [s["t"] for s in first["steps"]] == [0]  # the first step alone
        sent = time.monotonic()
        ws.send_text('{"type": "stop"}')
        rest = receive_until(ws, "done")
        assert time.monotonic() - sent < 0.5  # the episode had a second left
        assert rest[-1]["reason"] == "stopped" and rest[-1]["length"] <= 2
        assert active_rollouts(client) == 0  # freed before its done was sent, not some time after
        ws.send_text(start())  # still usable, on the server's one slot, without waiting
        assert receive_until(ws, "done")[-1]["reason"] == "terminated"
        ws.send_text('{"type": "stop"}')  # nothing running: ignored
        ws.send_text('{"type": "bogus"}')
        assert strict_json(ws.receive_text())["code"] == "unknown_type"


def test_a_new_start_replaces_the_running_rollout(client: TestClient) -> None:
    with connect(client) as ws:
        ws.send_text(start(fps=4))
        assert strict_json(ws.receive_text())["steps"][0]["t"] == 0
        ws.send_text(start())
        messages = receive_until(ws, "done")
        assert messages[-1]["reason"] == "stopped"
        replacement = receive_until(ws, "done")
        assert replacement[0]["type"] == "steps" and replacement[0]["steps"][0]["t"] == 0
        assert replacement[-1]["reason"] == "terminated"


def test_disconnect_mid_episode_frees_the_slot(make_client: AppFactory) -> None:
    client = make_client(max_concurrent_rollouts=1)
    with connect(client) as ws:
        ws.send_text(start(fps=1))  # about 5 s left when the client leaves
        assert strict_json(ws.receive_text())["type"] == "steps"
        assert client.get("/api/health").json()["rollouts"] == {"active": 1, "capacity": 1}
    assert wait_for_free_slots(client) < 2.0  # one paced step is 1 s; the episode had 4 s more
    with connect(client) as ws:
        ws.send_text(start())
        assert receive_until(ws, "done", "error")[-1]["type"] == "done"


def test_busy_past_the_bound(make_client: AppFactory) -> None:
    client = make_client(max_concurrent_rollouts=1)
    with connect(client) as second:
        with connect(client) as first:
            first.send_text(start(fps=2))
            assert strict_json(first.receive_text())["type"] == "steps"
            second.send_text(start())
            error = strict_json(second.receive_text())
            assert error["type"] == "error" and error["code"] == "busy"
            response = client.post(
                f"/api/checkpoints/{CCDST}/rollouts", json={"desired_return": [-1, 1], "desired_horizon": 1}
            )
            assert response.status_code == 429 and response.headers["retry-after"] == "1"
            assert "rollout slots" in response.json()["detail"]
        wait_for_free_slots(client)
        second.send_text(start())  # the same connection, now that a slot is free
        assert receive_until(second, "done")[-1]["type"] == "done"


@pytest.mark.parametrize(
    ("message", "code", "fragment"),
    [
        ("{oops", "bad_json", "not valid JSON"),
        ('{"type": "fly"}', "unknown_type", "'fly'"),
        ('{"type": "start", "checkpoint": "ccdst"}', "invalid_message", "desired_return"),
        (start(desired_return=[1.0, 2.0, 3.0]), "invalid_command", "needs 2 values"),
        (start(desired_horizon=2001), "invalid_command", "maximum of 2000"),
        (start(desired_horizon=0), "invalid_message", "greater than or equal to 1"),
        (start(desired_return=[float("nan"), 1.0]), "invalid_message", "finite"),
        (start(desired_return=[float("-inf"), 1.0]), "invalid_message", "finite"),
        (start(checkpoint="missing"), "not_found", "'missing'"),
        (start(checkpoint="../ccdst"), "not_found", "'../ccdst'"),
    ],
)
def test_bad_messages_keep_the_connection(client: TestClient, message: str, code: str, fragment: str) -> None:
    with connect(client) as ws:
        ws.send_text(message)
        error = strict_json(ws.receive_text())
        assert (error["type"], error["code"]) == ("error", code)
        assert fragment in error["message"]
        ws.send_text(start())
        assert receive_until(ws, "done")[-1]["type"] == "done"


def test_binary_frames_are_refused(client: TestClient) -> None:
    with connect(client) as ws:
        ws.send_bytes(b"\x00\x01")
        assert strict_json(ws.receive_text())["code"] == "bad_json"


def test_a_failing_rollout_reports_and_frees_its_slot(client: TestClient, monkeypatch: pytest.MonkeyPatch) -> None:
    real_rollout = server.streaming.rollout_command

    def failing_rollout(*args: Any, **kwargs: Any) -> Iterator[Any]:
        steps = real_rollout(*args, **kwargs)
        yield next(steps)
        raise RuntimeError("the environment exploded")

    monkeypatch.setattr(server.streaming, "rollout_command", failing_rollout)
    with connect(client) as ws:
        ws.send_text(start())
        messages = receive_until(ws, "error")
        assert messages[-1]["code"] == "rollout_failed" and "exploded" in messages[-1]["message"]
        assert active_rollouts(client) == 0
        monkeypatch.setattr(server.streaming, "rollout_command", real_rollout)
        ws.send_text(start())
        assert receive_until(ws, "done")[-1]["type"] == "done"


def test_token_is_required_when_set(make_client: AppFactory) -> None:
    client = make_client(token="s3cret")
    for path in ("/ws/rollout", "/ws/rollout?token=wrong"):
        with client.websocket_connect(path) as ws:
            error = strict_json(ws.receive_text())
            assert (error["type"], error["code"]) == ("error", "unauthorized")
    with connect(client, "/ws/rollout?token=s3cret") as ws:
        ws.send_text(start())
        assert receive_until(ws, "done")[-1]["type"] == "done"


def test_cross_site_pages_cannot_connect(client: TestClient) -> None:
    with client.websocket_connect("/ws/rollout", headers={"Origin": "http://evil.example"}) as ws:
        assert strict_json(ws.receive_text())["code"] == "unauthorized"
    with connect(client, headers={"Origin": "http://testserver"}):
        pass  # the hello arrived: same-site pages may connect
