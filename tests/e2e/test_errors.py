"""Every server error shows up in the page, in words, and the page recovers.

The websocket is replaced by a scripted one (Playwright's route_web_socket) speaking the real
protocol, built from server/protocol.py's models, so a busy server, a rejected command and a
dropped connection happen exactly when the test says.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import pytest
from e2e_helpers import CCDST, result

from server.protocol import DoneMessage, ErrorMessage, HelloMessage, Limits, Step, StepsMessage

pytestmark = pytest.mark.e2e

HELLO = HelloMessage(
    server_version="test",
    limits=Limits(max_horizon=50, max_rollout_steps=500, max_episodes=100, max_abs_return=1000.0),
).model_dump_json()


def episode(start: dict[str, Any], achieved: list[float]) -> list[str]:
    """The messages of a two-step CCDST episode for `start`."""
    desired, horizon = start["desired_return"], start["desired_horizon"]
    steps = [
        Step(
            t=t,
            observation=[0.0, float(t)],
            action=[0.5],
            reward=[-1.0, 0.0],
            accrued_return=[-1.0 * (t + 1), 0.0],
            desired_return=[desired[0] + t + 1, desired[1]],
            desired_horizon=horizon - t - 1,
            terminated=False,
            truncated=False,
        )
        for t in range(2)
    ]
    messages = [StepsMessage(steps=[step]).model_dump_json() for step in steps]  # as the server sends them
    done = DoneMessage(
        checkpoint=start["checkpoint"],
        seed=start["seed"],
        desired_return=desired,
        desired_horizon=horizon,
        achieved_return=achieved,
        length=2,
        reason="terminated",
    )
    return [*messages, done.model_dump_json()]


class ScriptedSocket:
    """Answers each `start` with the next reply in `replies` (a function of the start message)."""

    def __init__(self, replies: list[Callable[[Any, dict[str, Any]], None]]) -> None:
        self.replies = replies
        self.connections = 0
        self.starts: list[dict[str, Any]] = []

    def __call__(self, socket: Any) -> None:
        self.connections += 1
        socket.send(HELLO)

        def on_message(text: str | bytes) -> None:
            message = json.loads(text)
            if message["type"] != "start":
                return
            self.starts.append(message)
            self.replies[min(len(self.starts), len(self.replies)) - 1](socket, message)

        socket.on_message(on_message)


def reply_error(code: str, text: str) -> Callable[[Any, dict[str, Any]], None]:
    return lambda socket, start: socket.send(ErrorMessage(code=code, message=text).model_dump_json())  # type: ignore[arg-type]


def reply_episode(achieved: list[float]) -> Callable[[Any, dict[str, Any]], None]:
    def reply(socket: Any, start: dict[str, Any]) -> None:
        for text in episode(start, achieved):
            socket.send(text)

    return reply


def open_with(page: Any, script: ScriptedSocket, query: str = "") -> None:
    page.route_web_socket("**/ws/rollout*", script)
    page.goto(f"/?checkpoint={CCDST}{query}")
    page.wait_for_function("() => Number(document.getElementById('front-plots').dataset.frontPoints) > 0")


def run_typed(page: Any, desired: list[float], horizon: int) -> None:
    page.fill("#return-0", str(desired[0]))
    page.fill("#return-1", str(desired[1]))
    page.fill("#horizon", str(horizon))
    page.select_option("#speed", "max")
    page.click("#run-button")


def test_a_busy_server_is_said_so_and_the_page_retries(page: Any) -> None:
    script = ScriptedSocket(
        [reply_error("busy", "all 4 rollout slots are in use; try again shortly"), reply_episode([-2.0, 3.5])]
    )
    open_with(page, script)
    run_typed(page, [-2.0, 3.9], 2)
    busy = page.locator('#banner [data-key="rollout"]')
    busy.wait_for()
    assert "busy" in busy.inner_text() and "Trying again" in busy.inner_text()
    assert page.locator("#episode-status").inner_text() == "Waiting for a free slot…"
    shown = result(page)  # the automatic retry got a slot
    assert shown["achieved_return"] == [-2.0, 3.5]
    assert len(script.starts) == 2 and script.starts[1]["desired_return"] == [-2.0, 3.9]
    assert page.locator('#banner [data-key="rollout"]').count() == 0


def test_a_command_the_server_rejects_shows_its_reason_by_the_form(page: Any) -> None:
    reason = "desired_return needs 2 values (time, treasure) for ccdst-v0, got 3"
    open_with(page, ScriptedSocket([reply_error("invalid_command", reason)]))
    run_typed(page, [-2.0, 3.9], 2)
    page.wait_for_function("() => document.getElementById('form-error').textContent.length > 0")
    assert reason in page.locator("#form-error").inner_text()
    assert page.locator("#episode-status").get_attribute("data-state") == "error"
    assert page.locator("#run-button").is_enabled()


def test_the_server_limit_from_hello_is_checked_inline(page: Any) -> None:
    open_with(page, ScriptedSocket([reply_episode([-1.0, 1.0])]))
    page.fill("#horizon", "51")  # the scripted hello says at most 50
    page.click("#run-button")
    assert page.locator("#horizon-error").inner_text() == "At most 50 steps on this server."
    page.fill("#return-0", "1500")  # and at most 1000 in magnitude for a return
    page.click("#run-button")
    assert page.locator("#return-0-error").inner_text() == "Too large: use a value between −1e3 and 1e3."


def test_a_dropped_connection_is_reported_and_the_page_reconnects(page: Any) -> None:
    def drop_mid_episode(socket: Any, start: dict[str, Any]) -> None:
        socket.send(episode(start, [-2.0, 3.5])[0])
        socket.close()

    script = ScriptedSocket([drop_mid_episode, reply_episode([-2.0, 3.5])])
    open_with(page, script)
    run_typed(page, [-2.0, 3.9], 2)
    lost = page.locator('#banner [data-key="server-down"]')
    lost.wait_for()
    assert "dropped during the episode" in lost.inner_text()
    assert page.locator("#episode-status").inner_text() == "Connection lost"
    # It reconnects by itself, says so in the same one message, and the episode can be run again.
    page.wait_for_function(
        "() => document.querySelector('#banner [data-key=\"server-down\"]')?.textContent.includes('Reconnected')"
    )
    assert script.connections == 2
    assert page.locator("#banner .banner-item").count() == 1
    lost.get_by_role("button", name="Run again").click()
    assert result(page)["achieved_return"] == [-2.0, 3.5]


def test_a_link_to_a_missing_checkpoint_says_so(page: Any) -> None:
    page.goto("/?checkpoint=no-such-policy&return=1,2&horizon=3")
    page.locator('#banner [data-key="url"]').wait_for()
    assert "no-such-policy" in page.locator('#banner [data-key="url"]').inner_text()
    assert page.locator("#episode-status").get_attribute("data-state") == "idle"
