"""The rollout websocket's wire protocol: every message, defined once.

Each message is a JSON text frame with a `type` tag. The client sends `start` and `stop`; the
server sends `hello` on connect, then `steps` (and `frame`) messages and one `done` per rollout,
and `error` whenever something is wrong (the connection stays open and usable).

- A `steps` message carries one or more consecutive environment steps, in order. The first step
  of a rollout always comes alone (so it shows at once); after that a message holds the steps that
  are ready: at most `MAX_STEPS_PER_MESSAGE`, none held back longer than `MAX_STEP_DELAY` seconds,
  and every pending step is sent before a `frame`, before a paced pause and before `done`. A paced
  rollout (`fps` set) therefore sends one step per message. (Version 1 sent a `step` message per
  step; one websocket frame per step cost more than the lander's own step.)

- `start` begins a rollout of a checkpoint for a command. A `start` while a rollout is running
  stops that one first: its `done` (reason "stopped") arrives before the new rollout's first step.
- `stop` ends the running rollout within one environment step; its `done` follows. A `stop` with
  nothing running is ignored.
- Frames are JPEG, base64-encoded in a JSON `frame` message (one `<img src="data:...">` away from
  the screen), sent after the `steps` message holding the step of the same `t`, every `frame_every`-th step and at most
  `frame_fps` times a second; the last step's frame is always sent.

- `hello` carries the server's `limits` (the same object as GET /api/limits): what a command and a
  `start` may ask of this server, so the page checks its form against the server it talks to.
  (Version 2 sent `max_horizon` and `max_rollout_steps` at the top level of `hello`.)

frontend/protocol.js is generated from this module's JSON schema: its block between
`// BEGIN GENERATED PROTOCOL` and `// END GENERATED PROTOCOL` is written by
`python -m server.protocol --write` (`make protocol`), every message type with its fields and
their bounds, and `python -m server.protocol --check` (and tests/server/test_protocol_sync.py)
fails when the file differs from what this module would write.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Annotated, Any, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError
from pydantic.json_schema import models_json_schema

from agent.command import MAX_COMMAND_VALUE
from agent.reliability import MAX_RUNS as MAX_RELIABILITY_RUNS
from server.jsonsafe import MAX_OBJECTIVES, MAX_SEED, CommandValue, Horizon, JsonFloat

PROTOCOL_VERSION = 3
MAX_MESSAGE_BYTES = 64 * 1024  # of a client message
MAX_STEPS_PER_MESSAGE = 64
MAX_STEP_DELAY = 0.02  # seconds a ready step may wait for others to share its message
MAX_MAP_CELLS = 900  # of one outcome map (30 x 30): each cell is an episode, all in one rollout slot
MAX_RUN_STEPS = 100_000_000  # largest budget of a training run started from the dashboard (POST /api/runs)

ErrorCode = Literal[
    "bad_json",  # the frame is not a JSON object (or not text)
    "unknown_type",  # missing or unknown `type`
    "invalid_message",  # a known type with missing or malformed fields
    "invalid_command",  # the command does not fit the checkpoint or the server's limits
    "unauthorized",  # missing or wrong token
    "not_found",  # no checkpoint with that id
    "broken_checkpoint",  # the checkpoint exists but cannot be loaded
    "busy",  # every rollout slot is taken; try again shortly
    "rollout_failed",  # the environment or policy raised during the rollout
]
DoneReason = Literal["terminated", "truncated", "stopped"]

MAX_FRAME_EVERY = 10_000
MAX_FRAME_FPS = 1000.0
MAX_FPS = 10_000.0
# Lower bounds on the pace: a start at fps 0.001 held a rollout slot for 1,000 s a step, and fps
# 1e-300 overflowed the pacer's wait. The server's wall-clock limit (`limits.max_rollout_seconds`)
# bounds what is left.
MIN_FRAME_FPS = 0.1
MIN_FPS = 1.0


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid")


# ----------------------------------------------------------------------------- client -> server
class StartMessage(_Message):
    """Roll out a checkpoint's policy conditioned on (desired_return, desired_horizon)."""

    type: Literal["start"] = "start"
    checkpoint: str = Field(min_length=1, max_length=200, description="registry id of the checkpoint")
    desired_return: list[CommandValue] = Field(min_length=1, max_length=MAX_OBJECTIVES)
    desired_horizon: Horizon
    seed: int | None = Field(default=0, ge=0, le=MAX_SEED, description="environment seed (null: random)")
    frames: bool = Field(default=False, description="send JPEG frames of the env's render")
    frame_every: int = Field(default=1, ge=1, le=MAX_FRAME_EVERY, description="send a frame every n-th step")
    frame_fps: float | None = Field(
        default=None, ge=MIN_FRAME_FPS, le=MAX_FRAME_FPS, description="at most this many frames a second"
    )
    fps: float | None = Field(
        default=None,
        ge=MIN_FPS,
        le=MAX_FPS,
        description="pace the stream at most this many steps a second (null: as fast as the environment runs)",
    )


class StopMessage(_Message):
    """End the running rollout (its `done` message follows)."""

    type: Literal["stop"] = "stop"


ClientMessage = Annotated[StartMessage | StopMessage, Field(discriminator="type")]


# ----------------------------------------------------------------------------- server -> client
class Limits(_Message):
    """What a command and a `start` may ask of this server (in `hello`, and at GET /api/limits).

    The first three are the server's settings; the rest are this protocol's fixed bounds, repeated
    here so a client reads every limit from one object."""

    max_horizon: int = Field(description="largest desired_horizon a command may ask for")
    max_rollout_steps: int = Field(description="environment steps after which a rollout is truncated")
    max_episodes: int = Field(description="most episodes of one REST rollout request")
    max_abs_return: float = Field(
        default=MAX_COMMAND_VALUE, description="desired_return entries lie in [-max_abs_return, max_abs_return]"
    )
    max_objectives: int = Field(default=MAX_OBJECTIVES, description="most desired_return entries")
    max_seed: int = Field(default=MAX_SEED, description="seeds lie in [0, max_seed] (or null: random)")
    max_frame_every: int = Field(default=MAX_FRAME_EVERY, description="largest frame_every")
    max_frame_fps: float = Field(default=MAX_FRAME_FPS, description="largest frame_fps")
    max_fps: float = Field(default=MAX_FPS, description="largest fps (pace)")
    min_fps: float = Field(default=MIN_FPS, description="smallest fps (pace)")
    min_frame_fps: float = Field(default=MIN_FRAME_FPS, description="smallest frame_fps")
    max_rollout_seconds: float = Field(
        default=300.0, description="wall-clock seconds after which a streamed rollout is truncated"
    )
    max_reliability_runs: int = Field(
        default=MAX_RELIABILITY_RUNS, description="most runs of one reliability request (POST .../reliability)"
    )
    max_map_cells: int = Field(
        default=MAX_MAP_CELLS, description="most cells (columns x rows) of one outcome map (POST .../outcome-map)"
    )
    max_run_steps: int = Field(
        default=MAX_RUN_STEPS, description="largest steps of a training run started with POST /api/runs"
    )


class HelloMessage(_Message):
    """Sent once on connect: the protocol version and the limits commands must respect."""

    type: Literal["hello"] = "hello"
    protocol_version: int = PROTOCOL_VERSION
    server_version: str
    limits: Limits


class Step(_Message):
    """One environment step (an element of a `steps` message): what the policy saw and did, and
    the command left after it."""

    t: int = Field(description="0-based step index")
    observation: list[JsonFloat]
    action: list[JsonFloat]
    reward: list[JsonFloat]
    accrued_return: list[JsonFloat] = Field(description="sum of rewards up to and including this step")
    desired_return: list[JsonFloat] = Field(description="the remaining desired return after this step")
    desired_horizon: JsonFloat = Field(description="the remaining desired horizon after this step")
    terminated: bool
    truncated: bool


class StepsMessage(_Message):
    """Consecutive environment steps of the running rollout, oldest first."""

    type: Literal["steps"] = "steps"
    steps: list[Step] = Field(min_length=1, max_length=MAX_STEPS_PER_MESSAGE)


class FrameMessage(_Message):
    """The env's render after step `t`, as a base64 JPEG."""

    type: Literal["frame"] = "frame"
    t: int
    mime: Literal["image/jpeg"] = "image/jpeg"
    width: int
    height: int
    data: str = Field(description="base64 of the JPEG bytes")


class DoneMessage(_Message):
    """The rollout ended: what was asked for against what was achieved."""

    type: Literal["done"] = "done"
    checkpoint: str
    seed: int | None
    desired_return: list[JsonFloat] = Field(description="the command as started")
    desired_horizon: int
    achieved_return: list[JsonFloat]
    length: int = Field(description="environment steps taken")
    reason: DoneReason


class ErrorMessage(_Message):
    """Something was wrong; the connection stays open (except after `unauthorized`)."""

    type: Literal["error"] = "error"
    code: ErrorCode
    message: str


ServerMessage = Annotated[
    HelloMessage | StepsMessage | FrameMessage | DoneMessage | ErrorMessage, Field(discriminator="type")
]

# ----------------------------------------------------------------------------- REST: reliability
# POST /api/checkpoints/{id}/reliability runs one command `runs` times (seeds seed, seed + 1, ...)
# through agent.reliability and counts how often each condition held; GET the same path for the
# task's preset conditions. Defined here, beside the websocket's messages, so every wire shape has
# one definition.
Comparison = Literal[">", ">=", "<", "<="]
MAX_CONDITIONS = 8


class ReliabilityCondition(_Message):
    """A bound on one outcome of each run: an objective's achieved return (0-based `objective`), or
    with `objective` null the episode's length in steps."""

    objective: int | None = Field(ge=0, lt=MAX_OBJECTIVES, description="objective index (null: the length)")
    comparison: Comparison
    threshold: CommandValue
    label: str = Field(default="", max_length=80, description='what a person calls it ("lands")')


class ReliabilityRequest(_Message):
    """Run one command `runs` times."""

    desired_return: list[CommandValue] = Field(min_length=1, max_length=MAX_OBJECTIVES)
    desired_horizon: Horizon
    seed: int | None = Field(
        default=0, ge=0, le=MAX_SEED, description="seed of the first run; run k uses seed + k (null: random)"
    )
    runs: int = Field(ge=1, description="how many runs (at most limits.max_reliability_runs)")
    conditions: list[ReliabilityCondition] = Field(default_factory=list, max_length=MAX_CONDITIONS)


class ReliabilityRun(_Message):
    """One run: its seed, what it achieved, and per condition (in request order) whether it held."""

    seed: int | None
    achieved_return: list[JsonFloat]
    length: int
    held: list[bool]


class ConditionCount(ReliabilityCondition):
    """A condition of the request with its description and the number of runs it held in."""

    description: str = Field(description='e.g. "lands (landing > 0)" or "time > -150"')
    held: int
    runs: int


class ReliabilityResult(_Message):
    """The runs of one command and how reliably each condition held."""

    checkpoint: str
    desired_return: list[JsonFloat]
    desired_horizon: int
    runs: list[ReliabilityRun]
    conditions: list[ConditionCount]
    identical: bool = Field(description="every run achieved exactly the same return in the same steps")
    deterministic_env: bool = Field(description="the task has no randomness a seed could change")


class ReliabilityInfo(_Message):
    """What a reliability request can ask of a checkpoint: its task's preset conditions."""

    checkpoint: str
    env_id: str
    deterministic_env: bool
    max_runs: int
    preset_conditions: list[ReliabilityCondition]


# ----------------------------------------------------------------------------- REST: outcome map
# POST /api/checkpoints/{id}/outcome-map rolls a grid of commands out once each (agent/outcome_map.py)
# and streams the result as newline-delimited JSON, one of these messages a line: `map` (the grid),
# `map_cells` (cells as their episodes end, in no particular order), then `map_done` or, if the
# rollouts fail part-way, `map_error`. Errors before the first line are ordinary JSON error responses.
class OutcomeMapRequest(_Message):
    """A grid of commands: two objectives spanned (x across, y up), the others held."""

    x_objective: int = Field(default=0, ge=0, lt=MAX_OBJECTIVES)
    y_objective: int = Field(default=1, ge=0, lt=MAX_OBJECTIVES)
    columns: int = Field(default=20, ge=2, le=MAX_MAP_CELLS // 2)
    rows: int = Field(default=20, ge=2, le=MAX_MAP_CELLS // 2)
    x_range: list[CommandValue] | None = Field(
        default=None,
        min_length=2,
        max_length=2,
        description="[low, high] desired return on x (null: the front's, 10% wider)",
    )
    y_range: list[CommandValue] | None = Field(default=None, min_length=2, max_length=2, description="as x_range, on y")
    held_point: int = Field(default=0, ge=0, description="front point whose command holds the objectives off the axes")
    held_return: list[CommandValue] | None = Field(
        default=None,
        min_length=1,
        max_length=MAX_OBJECTIVES,
        description="the held values, one per objective (the axes' entries are ignored); overrides held_point",
    )
    desired_horizon: Horizon | None = Field(
        default=None, description="every cell's horizon (null: that of the front command nearest the cell)"
    )
    seed: int | None = Field(default=0, ge=0, le=MAX_SEED, description="every cell's environment seed")


class MapCell(_Message):
    """One cell's command and what its episode achieved."""

    index: int = Field(description="row * columns + column")
    column: int
    row: int
    desired_return: list[JsonFloat]
    desired_horizon: int
    achieved_return: list[JsonFloat]
    length: int
    shortfall: JsonFloat = Field(
        description="worst normalised shortfall over the objectives (agent.evaluation.worst_shortfalls on value_range)"
    )


class MapMessage(_Message):
    """The first line: the grid the cells will fill."""

    type: Literal["map"] = "map"
    checkpoint: str
    x_objective: int
    y_objective: int
    x_values: list[JsonFloat]
    y_values: list[JsonFloat]
    held_return: list[JsonFloat] = Field(description="the first cell's command: the held values, and the axes' lows")
    value_range: list[JsonFloat] = Field(description="per objective, the scale of the shortfall (the front's spread)")
    tolerance: float = Field(description="a cell whose shortfall is at most this delivered its command (fidelity)")
    cells: int
    cached: bool = Field(description="the map was computed before and is served from the cache")


class MapCellsMessage(_Message):
    """Cells whose episodes have ended."""

    type: Literal["map_cells"] = "map_cells"
    cells: list[MapCell]
    finished: int = Field(description="cells finished so far, these included")


class MapDoneMessage(_Message):
    """The last line of a complete map."""

    type: Literal["map_done"] = "map_done"
    cells: int
    seconds: float = Field(description="wall-clock seconds the rollouts took (0 when cached)")
    cached: bool


class MapErrorMessage(_Message):
    """The rollouts failed part-way; the map is incomplete (and not cached)."""

    type: Literal["map_error"] = "map_error"
    message: str


MAP_MESSAGES: tuple[type[_Message], ...] = (MapMessage, MapCellsMessage, MapDoneMessage, MapErrorMessage)


CLIENT_MESSAGES: tuple[type[_Message], ...] = (StartMessage, StopMessage)
SERVER_MESSAGES: tuple[type[_Message], ...] = (HelloMessage, StepsMessage, FrameMessage, DoneMessage, ErrorMessage)
# Objects nested in messages (by name): their fields are part of the protocol too.
RECORDS: dict[str, type[_Message]] = {"step": Step, "limits": Limits}
_client_adapter: TypeAdapter[StartMessage | StopMessage] = TypeAdapter(ClientMessage)


class ProtocolError(ValueError):
    """A client message that cannot be acted on, with the error code to answer it with."""

    def __init__(self, code: ErrorCode, message: str) -> None:
        super().__init__(message)
        self.code: ErrorCode = code
        self.message = message


def _describe_validation(exc: ValidationError) -> str:
    parts = []
    for error in exc.errors()[:3]:
        loc = error["loc"][1:]  # the first element is the union's tag, already named by the caller
        field = ".".join(str(part) for part in loc) or "message"
        parts.append(f"{field}: {error['msg']}")
    more = f" (and {exc.error_count() - 3} more)" if exc.error_count() > 3 else ""
    return "; ".join(parts) + more


def parse_client_message(raw: str) -> StartMessage | StopMessage:
    """Parse one text frame from a client, raising ProtocolError with the right code."""
    if len(raw) > MAX_MESSAGE_BYTES:
        raise ProtocolError("bad_json", f"message is {len(raw)} bytes; at most {MAX_MESSAGE_BYTES} allowed")
    try:
        data = json.loads(raw)
    except (ValueError, RecursionError) as exc:  # ValueError: also ints past Python's digit limit
        raise ProtocolError("bad_json", f"not valid JSON: {exc}") from None
    if not isinstance(data, dict):
        raise ProtocolError("bad_json", f"expected a JSON object, got {type(data).__name__}")
    known = [model.model_fields["type"].default for model in CLIENT_MESSAGES]
    if data.get("type") not in known:
        raise ProtocolError("unknown_type", f"unknown message type {data.get('type')!r}; expected one of {known}")
    try:
        return _client_adapter.validate_python(data)
    except ValidationError as exc:
        raise ProtocolError("invalid_message", f"{data['type']}: {_describe_validation(exc)}") from None


def _fields(model: type[BaseModel]) -> list[str]:
    return [name for name in model.model_fields if name != "type"]


def describe_protocol() -> dict[str, Any]:
    """Version and field names of every message and nested record: what the frontend's mirror
    must match."""
    return {
        "version": PROTOCOL_VERSION,
        "client": {model.model_fields["type"].default: _fields(model) for model in CLIENT_MESSAGES},
        "server": {model.model_fields["type"].default: _fields(model) for model in SERVER_MESSAGES},
        "records": {name: _fields(model) for name, model in RECORDS.items()},
    }


def protocol_json_schema() -> dict[str, Any]:
    """The JSON schema of both message unions (what frontend/protocol.js is generated from)."""
    return {
        "version": PROTOCOL_VERSION,
        "client": TypeAdapter(ClientMessage).json_schema(),
        "server": TypeAdapter(ServerMessage).json_schema(),
    }


# ----------------------------------------------------------------------------- frontend/protocol.js
FRONTEND_PROTOCOL = Path(__file__).resolve().parent.parent / "frontend" / "protocol.js"
BEGIN_MARKER = "// BEGIN GENERATED PROTOCOL"
END_MARKER = "// END GENERATED PROTOCOL"
_GENERATED_BLOCK = re.compile(rf"^{re.escape(BEGIN_MARKER)}.*?^{re.escape(END_MARKER)}$", re.S | re.M)


def _field_schemas(
    model: type[BaseModel], schema: dict[str, Any], records: dict[str, type[_Message]] = RECORDS
) -> dict[str, Any]:
    """A message's fields (not `type`) as in the JSON schema, with nested records named, not referenced."""
    record_names = {cls.__name__: name for name, cls in records.items()}

    def resolve(node: Any) -> Any:
        if isinstance(node, dict):
            if "$ref" in node:
                return {"record": record_names[node["$ref"].rsplit("/", 1)[-1]]}
            return {key: resolve(value) for key, value in node.items() if key != "title"}
        if isinstance(node, list):
            return [resolve(item) for item in node]
        return node

    definition = schema["$defs"][model.__name__]
    return {name: resolve(field) for name, field in definition["properties"].items() if name != "type"}


def _outcome_map_description() -> dict[str, Any]:
    """The outcome map's request, its streamed messages and their `cell` record, with their bounds."""
    models: tuple[type[_Message], ...] = (OutcomeMapRequest, MapCell, *MAP_MESSAGES)
    _, schema = models_json_schema([(model, "validation") for model in models], ref_template="#/$defs/{model}")
    records: dict[str, type[_Message]] = {"cell": MapCell}
    return {
        "request": _field_schemas(OutcomeMapRequest, schema, records),
        "messages": {m.model_fields["type"].default: _field_schemas(m, schema, records) for m in MAP_MESSAGES},
        "records": {"cell": _field_schemas(MapCell, schema, records)},
    }


def frontend_description() -> dict[str, Any]:
    """What frontend/protocol.js's `PROTOCOL` holds: the version, every message type's fields with
    their JSON-schema bounds (limits included), nested records, error codes and done reasons."""
    schema = protocol_json_schema()
    defs = {**schema["client"]["$defs"], **schema["server"]["$defs"]}
    merged = {"$defs": defs}
    tag = lambda model: model.model_fields["type"].default  # noqa: E731
    return {
        "version": PROTOCOL_VERSION,
        "client": {tag(model): _field_schemas(model, merged) for model in CLIENT_MESSAGES},
        "server": {tag(model): _field_schemas(model, merged) for model in SERVER_MESSAGES},
        "records": {name: _field_schemas(model, merged) for name, model in RECORDS.items()},
        "error_codes": list(get_args(ErrorCode)),
        "done_reasons": list(get_args(DoneReason)),
        "outcome_map": _outcome_map_description(),
    }


def frontend_block() -> str:
    """The generated block of frontend/protocol.js, markers included."""
    body = json.dumps(frontend_description(), indent=2)
    return (
        f"{BEGIN_MARKER}: `python -m server.protocol --write` (make protocol) writes this block "
        "from server/protocol.py; do not edit it by hand.\n"
        f"export const PROTOCOL = {body};\n"
        f"{END_MARKER}"
    )


def frontend_drift(path: Path = FRONTEND_PROTOCOL) -> str | None:
    """None when `path`'s generated block is what `frontend_block()` writes, else what is wrong."""
    if not path.is_file():
        return f"{path} does not exist: frontend/protocol.js is where the page's copy of the protocol lives"
    match = _GENERATED_BLOCK.search(path.read_text(encoding="utf-8"))
    if match is None:
        return f"{path} has no block between '{BEGIN_MARKER}' and '{END_MARKER}'"
    if match.group(0) == frontend_block():
        return None
    import difflib

    diff = difflib.unified_diff(
        match.group(0).splitlines(), frontend_block().splitlines(), "frontend/protocol.js", "server/protocol.py", n=1
    )
    return f"{path} differs from server/protocol.py; run `make protocol`:\n" + "\n".join(list(diff)[:40])


def write_frontend(path: Path = FRONTEND_PROTOCOL) -> bool:
    """Rewrite `path`'s generated block (the rest of the file is kept); True if it changed."""
    text = path.read_text(encoding="utf-8")
    if _GENERATED_BLOCK.search(text) is None:
        raise ValueError(f"{path} has no block between '{BEGIN_MARKER}' and '{END_MARKER}' to replace")
    updated = _GENERATED_BLOCK.sub(lambda _: frontend_block(), text, count=1)
    if updated != text:
        path.write_text(updated, encoding="utf-8")
    return updated != text


def main(argv: list[str]) -> int:
    """`python -m server.protocol [--schema | --write | --check]`: print the field lists (or the
    full JSON schema), regenerate frontend/protocol.js's block, or fail (exit 1) if it drifted."""
    if "--write" in argv:
        changed = write_frontend()
        sys.stdout.write(f"{FRONTEND_PROTOCOL}: {'regenerated' if changed else 'already up to date'}\n")
        return 0
    if "--check" in argv:
        problem = frontend_drift()
        if problem:
            sys.stderr.write(problem + "\n")
            return 1
        return 0
    document = protocol_json_schema() if "--schema" in argv else describe_protocol()
    sys.stdout.write(json.dumps(document, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
