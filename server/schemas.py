"""Request and response models of the REST API: what enters and what leaves the server.

Every float that leaves is a `JsonFloat` (non-finite as null); free-form dicts from checkpoints
and the run store go through `finite_json` before they are put in a model.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from agent.config import PRESETS
from server.jsonsafe import MAX_OBJECTIVES, MAX_SEED, CommandValue, Horizon, JsonFloat
from server.protocol import MAX_RUN_STEPS


class _Out(BaseModel):
    model_config = ConfigDict(extra="forbid")


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")


# ----------------------------------------------------------------------------- system
class Capacity(_Out):
    active: int
    capacity: int


class HealthResponse(_Out):
    status: Literal["ok"] = "ok"
    version: str
    protocol_version: int
    rollouts: Capacity
    training_runs: Capacity
    auth_required: bool
    viser_url: str | None = Field(None, description="the 3-D view started beside this server, if any")


# ----------------------------------------------------------------------------- checkpoints
class CheckpointSummary(_Out):
    """One registry entry. A broken checkpoint has `status` "broken", its `error`, and nulls."""

    id: str
    status: Literal["ok", "broken"]
    error: str | None = None
    env_id: str | None = None
    objective_names: list[str] | None = None
    reward_dim: int | None = None
    action_type: Literal["box", "discrete"] | None = None
    steps: int | None = None
    seed: int | None = None
    created: str | None = None
    wall_time: JsonFloat = None
    metrics: dict[str, JsonFloat] = Field(default_factory=dict)
    ref_point: list[JsonFloat] | None = None
    max_return: list[JsonFloat] | None = None
    front_size: int | None = None


class CheckpointDetail(CheckpointSummary):
    """A checkpoint's full metadata (checkpoint.json), without paths."""

    env_kwargs: dict[str, Any] | None = None
    spaces: dict[str, Any] | None = None
    model: dict[str, Any] | None = None
    scaling_factor: list[JsonFloat] | None = None
    config: dict[str, Any] | None = None
    command: str | None = None
    versions: dict[str, str] | None = None


# ----------------------------------------------------------------------------- fronts
class FrontPointOut(_Out):
    desired_return: list[JsonFloat]
    desired_horizon: JsonFloat
    achieved_return: list[JsonFloat] = Field(description="mean over the evaluation rollouts")
    achieved_returns: list[list[JsonFloat]] = Field(description="one per evaluation rollout")
    length: JsonFloat
    dominated: bool = Field(
        default=False, description="another point of this front achieved at least as much everywhere and more somewhere"
    )


class CheckpointFront(_Out):
    checkpoint: str
    env_id: str
    objective_names: list[str]
    ref_point: list[JsonFloat]
    points: list[FrontPointOut]
    true_front: list[list[JsonFloat]] | None = Field(
        default=None,
        description=(
            "the environment's true Pareto front, where one is known (CCDST's from its geometry; "
            "mo-gymnasium's Deep Sea Treasure and Minecart from their pareto_front)"
        ),
    )


class FrontSnapshot(_Out):
    """The front a training run evaluated at `step` (points as the trainer logged them)."""

    id: int
    step: int
    time: JsonFloat
    points: list[dict[str, Any]]


class RunFronts(_Out):
    run_id: str
    fronts: list[FrontSnapshot]
    next_after: int = Field(description="pass as `after` to get only newer fronts")


# ----------------------------------------------------------------------------- rollouts
class RolloutRequest(_In):
    desired_return: list[CommandValue] = Field(min_length=1, max_length=MAX_OBJECTIVES)
    desired_horizon: Horizon
    seed: int | None = Field(
        default=0,
        ge=0,
        le=MAX_SEED,
        description="seed of the first episode; episode k uses seed + k, as `pcn eval` does (null: random)",
    )
    episodes: int = Field(default=1, ge=1, le=1000)


class EpisodeOut(_Out):
    seed: int | None
    achieved_return: list[JsonFloat]
    length: int


class RolloutResult(_Out):
    checkpoint: str
    desired_return: list[JsonFloat]
    desired_horizon: int
    episodes: list[EpisodeOut]
    achieved_return: list[JsonFloat] = Field(description="mean over the episodes")


# ----------------------------------------------------------------------------- runs
RunStatus = Literal["starting", "running", "finished", "failed", "stopped", "lost"]


class RunSummary(_Out):
    id: str
    env: str
    status: RunStatus
    started: JsonFloat = Field(description="unix time")
    finished: JsonFloat = None
    steps: int | None = Field(default=None, description="the run's step budget")
    seed: int | None = None
    checkpoint_id: str | None = Field(
        default=None, description="registry id of the run's checkpoint, once it is in this server's checkpoints folder"
    )
    sweep: str | None = None
    error: str | None = None
    managed: bool = Field(
        default=False, description="started by this server and still training (so it can be stopped here)"
    )
    stop_requested: bool = False


class MetricPoint(_Out):
    id: int = Field(description="the store's row id (increasing)")
    step: int
    name: str
    value: JsonFloat
    time: JsonFloat


class RunDetail(RunSummary):
    config: dict[str, Any] = Field(default_factory=dict)
    latest: dict[str, MetricPoint] = Field(default_factory=dict, description="last value of each metric")


class RunMetrics(_Out):
    run_id: str
    metrics: list[MetricPoint]
    next_after: int = Field(description="pass as `after` to get only newer rows")


def _preset_enum(schema: dict[str, Any]) -> None:
    schema["enum"] = sorted(PRESETS)


class StartRunRequest(_In):
    env: str = Field(description="environment preset", json_schema_extra=_preset_enum)
    steps: int = Field(ge=1, le=MAX_RUN_STEPS, description="environment steps to train for")
    seed: int = Field(default=0, ge=0, le=MAX_SEED)

    @field_validator("env")
    @classmethod
    def _known_preset(cls, env: str) -> str:
        if env not in PRESETS:
            raise ValueError(f"no preset for {env!r}; choose one of {sorted(PRESETS)}")
        return env


class Preset(_Out):
    env: str
    steps: int
    config: dict[str, Any]


class RunEventsEnd(_Out):
    """Data of the final `end` event."""

    run: RunSummary


# ----------------------------------------------------------------------------- kept evaluations (time travel)
class KeptEvaluationSummary(CheckpointSummary):
    """A training run's kept evaluation, usable wherever a checkpoint id is: its `id` is `<run id>@<step>`."""

    run_id: str
    step: int = Field(description="the environment step of the evaluation")


class RunEvaluations(_Out):
    run_id: str
    keep_evaluations: int | None = Field(
        default=None, description="the run's retention limit (its config's keep_evaluations; null if it has none)"
    )
    evaluations: list[KeptEvaluationSummary] = Field(description="oldest first")


# ----------------------------------------------------------------------------- exports
MAX_CLIP_WIDTH = 640
MAX_CLIP_FRAMES = 300
"""Most frames of a clip (server/exports.py thins longer episodes)."""
MAX_REPORT_POINTS = 8


class ClipRequest(_In):
    """One episode, recorded as a GIF or MP4 clip of the environment's frames."""

    desired_return: list[CommandValue] = Field(min_length=1, max_length=MAX_OBJECTIVES)
    desired_horizon: Horizon
    seed: int | None = Field(default=0, ge=0, le=MAX_SEED, description="environment seed (null: random)")
    format: Literal["gif", "mp4"] = "gif"
    fps: float = Field(default=20.0, ge=1.0, le=60.0, description="frames a second of the clip")
    width: int = Field(default=400, ge=64, le=MAX_CLIP_WIDTH, description="frames wider than this are downscaled")
    max_frames: int = Field(
        default=MAX_CLIP_FRAMES,
        ge=2,
        le=MAX_CLIP_FRAMES,
        description="most frames (a longer episode keeps every stride-th step's, stride a power of two, and the last)",
    )


class ReportRequest(_In):
    """A self-contained HTML report of a checkpoint: its front and chosen trade-offs with clips."""

    points: list[int] | None = Field(
        default=None,
        max_length=MAX_REPORT_POINTS,
        description="indices of the front points shown as trade-offs (null: up to 5 non-dominated ones, spread out)",
    )
    seed: int | None = Field(default=0, ge=0, le=MAX_SEED, description="seed of each trade-off's clip episode")
    clips: bool = Field(default=True, description="record a GIF of each trade-off's episode")
    width: int = Field(default=320, ge=64, le=MAX_CLIP_WIDTH, description="width of the clips' frames")
    clip_frames: int = Field(default=40, ge=2, le=MAX_CLIP_FRAMES, description="most frames of each clip")

    @field_validator("points")
    @classmethod
    def _distinct_indices(cls, points: list[int] | None) -> list[int] | None:
        if points is not None and (any(p < 0 for p in points) or len(set(points)) != len(points)):
            raise ValueError("points must be distinct front point indices (0 or more)")
        return points
