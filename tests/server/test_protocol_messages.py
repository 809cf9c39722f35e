"""The websocket protocol's one definition: parsing client messages and describing every message."""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server import protocol
from server.protocol import ProtocolError, StartMessage, StopMessage, parse_client_message

START = {"type": "start", "checkpoint": "ccdst", "desired_return": [-3.0, 4.5], "desired_horizon": 3}


def test_parses_start_with_defaults() -> None:
    message = parse_client_message(json.dumps(START))
    assert isinstance(message, StartMessage)
    assert (message.seed, message.frames, message.frame_every, message.fps) == (0, False, 1, None)


def test_parses_stop() -> None:
    assert isinstance(parse_client_message('{"type": "stop"}'), StopMessage)


def test_integral_float_horizon_is_accepted() -> None:
    message = parse_client_message(json.dumps({**START, "desired_horizon": 6.0}))
    assert isinstance(message, StartMessage) and message.desired_horizon == 6


@pytest.mark.parametrize(
    ("raw", "code", "fragment"),
    [
        ("{not json", "bad_json", "not valid JSON"),
        ("[1, 2]", "bad_json", "JSON object"),
        ('"start"', "bad_json", "JSON object"),
        ("1" * 5000, "bad_json", "not valid JSON"),
        ("{}", "unknown_type", "None"),
        ('{"type": "launch"}', "unknown_type", "'launch'"),
        ('{"type": "start"}', "invalid_message", "checkpoint: Field required"),
        (json.dumps({**START, "desired_return": []}), "invalid_message", "desired_return"),
        (json.dumps({**START, "desired_horizon": 0}), "invalid_message", "desired_horizon"),
        (json.dumps({**START, "desired_horizon": 2.5}), "invalid_message", "fractional part"),
        (json.dumps({**START, "desired_horizon": True}), "invalid_message", "boolean"),
        (json.dumps({**START, "desired_return": [1.0, float("nan")]}), "invalid_message", "finite"),
        (json.dumps({**START, "desired_return": [1.0, float("inf")]}), "invalid_message", "finite"),
        (json.dumps({**START, "desired_return": [1.0, 1e300]}), "invalid_message", "desired_return.1"),
        (json.dumps({**START, "seed": -1}), "invalid_message", "seed"),
        (json.dumps({**START, "frame_every": 0}), "invalid_message", "frame_every"),
        (json.dumps({**START, "surprise": 1}), "invalid_message", "surprise"),
        ("x" * (protocol.MAX_MESSAGE_BYTES + 1), "bad_json", "at most"),
    ],
)
def test_bad_messages_get_a_code_and_a_message(raw: str, code: str, fragment: str) -> None:
    with pytest.raises(ProtocolError) as caught:
        parse_client_message(raw)
    assert caught.value.code == code
    assert fragment in caught.value.message


def test_description_names_every_message_and_field() -> None:
    description = protocol.describe_protocol()
    assert description["version"] == protocol.PROTOCOL_VERSION
    assert set(description["client"]) == {"start", "stop"}
    assert set(description["server"]) == {"hello", "steps", "frame", "done", "error"}
    assert description["client"]["start"][:4] == ["checkpoint", "desired_return", "desired_horizon", "seed"]
    assert description["server"]["steps"] == ["steps"]
    assert "type" not in description["records"]["step"]
    assert {"t", "action", "reward", "accrued_return", "desired_return", "desired_horizon"} <= set(
        description["records"]["step"]
    )


def test_main_prints_description_and_schema(capsys: pytest.CaptureFixture[str]) -> None:
    assert protocol.main([]) == 0
    assert json.loads(capsys.readouterr().out) == protocol.describe_protocol()
    assert protocol.main(["--schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert schema["client"]["discriminator"]["propertyName"] == "type"
    assert set(schema["server"]["discriminator"]["mapping"]) == {"hello", "steps", "frame", "done", "error"}


_json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=10), children, max_size=4),
    max_leaves=12,
)
_start_like = st.fixed_dictionaries(
    {"type": st.sampled_from(["start", "stop", "START", ""])},
    optional={
        "checkpoint": _json_values,
        "desired_return": _json_values,
        "desired_horizon": _json_values,
        "seed": _json_values,
        "frames": _json_values,
        "frame_every": _json_values,
        "fps": _json_values,
    },
)


@given(st.one_of(_json_values.map(json.dumps), _start_like.map(json.dumps), st.text(max_size=50)))
@settings(max_examples=300, deadline=None)
def test_any_text_parses_or_raises_a_protocol_error(raw: str) -> None:
    try:
        message = parse_client_message(raw)
    except ProtocolError as exc:
        assert exc.code in ("bad_json", "unknown_type", "invalid_message") and exc.message
        return
    assert isinstance(message, StartMessage | StopMessage)
    if isinstance(message, StartMessage):
        assert message.desired_horizon >= 1 and all(abs(v) <= 1e9 for v in message.desired_return)
