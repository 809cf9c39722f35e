"""Checkpoints: a folder with model.safetensors, checkpoint.json and front.json.

A checkpoint is data: tensors in safetensors (never pickle), everything needed to rebuild the
network and its environment in JSON, and the learned front. Saving writes a temporary folder and
renames it into place, so a reader never sees half a checkpoint. Loading checks sizes, the format
version, every field (pydantic), the weights' sha256 and every tensor's name and shape, and raises
`CheckpointError` naming the file and the field.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from agent.model import ModelSpec, PCNModel, Policy

FORMAT_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
META_FILE = "checkpoint.json"
FRONT_FILE = "front.json"
MAX_JSON_BYTES = 8 * 1024 * 1024
MAX_WEIGHTS_BYTES = 512 * 1024 * 1024
MAX_DIM = 100_000
MAX_HIDDEN = 8192


class CheckpointError(ValueError):
    """A checkpoint folder that cannot be loaded; the message names the file and the field."""


def _known_format_version(value: int) -> int:
    if value != FORMAT_VERSION:
        raise ValueError(f"unknown format_version {value}; this pcn-explorer reads version {FORMAT_VERSION}")
    return value


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class EnvInfo(_Strict):
    id: str = Field(min_length=1, max_length=200)
    kwargs: dict[str, Any] = Field(default_factory=dict)


class BoxInfo(_Strict):
    type: Literal["box"] = "box"
    shape: list[int]
    low: list[float | None] | None = None
    high: list[float | None] | None = None


class DiscreteInfo(_Strict):
    type: Literal["discrete"] = "discrete"
    n: int = Field(gt=0, le=MAX_DIM)


class SpacesInfo(_Strict):
    observation: BoxInfo
    action: BoxInfo | DiscreteInfo = Field(discriminator="type")
    reward_dim: int = Field(gt=0, le=64)
    objective_names: list[str]


class ModelInfo(_Strict):
    obs_dim: int = Field(gt=0, le=MAX_DIM)
    action_dim: int = Field(gt=0, le=MAX_DIM)
    reward_dim: int = Field(gt=0, le=64)
    hidden_dim: int = Field(gt=0, le=MAX_HIDDEN)
    continuous: bool
    tanh_output: bool


class CheckpointMeta(_Strict):
    """The contents of checkpoint.json."""

    format_version: int
    env: EnvInfo
    spaces: SpacesInfo
    model: ModelInfo
    scaling_factor: list[float]
    max_return: list[float]
    ref_point: list[float]
    config: dict[str, Any]
    steps: int = Field(ge=0)
    seed: int
    wall_time: float = Field(ge=0)
    command: str
    metrics: dict[str, float | None]
    versions: dict[str, str]
    created: str
    weights_sha256: str = Field(pattern=r"^[0-9a-f]{64}$")

    _known_version = field_validator("format_version")(_known_format_version)

    @field_validator("scaling_factor", "max_return", "ref_point")
    @classmethod
    def _finite(cls, values: list[float]) -> list[float]:
        if not all(math.isfinite(v) for v in values):
            raise ValueError("values must be finite")
        return values


class FrontPoint(_Strict):
    desired_return: list[float]
    desired_horizon: float = Field(gt=0)
    achieved_returns: list[list[float]] = Field(min_length=1)
    """One achieved return per evaluation rollout (several seeds where the env is stochastic)."""
    achieved_return: list[float]
    """Mean of achieved_returns."""
    length: float = Field(ge=0)


class FrontFile(_Strict):
    format_version: int
    points: list[FrontPoint]

    _known_version = field_validator("format_version")(_known_format_version)


@dataclass
class Checkpoint:
    """A loaded checkpoint: its metadata, learned front and a ready policy."""

    path: Path
    meta: CheckpointMeta
    front: FrontFile
    policy: Policy

    @property
    def env_id(self) -> str:
        return self.meta.env.id

    def make_env(self, render_mode: str | None = None) -> gym.Env:
        """A fresh environment like the one the checkpoint was trained on."""
        import agent.envs  # noqa: F401  (registers the thesis environments)

        kwargs = dict(self.meta.env.kwargs)
        if render_mode is not None:
            kwargs["render_mode"] = render_mode
        return gym.make(self.meta.env.id, **kwargs)


def _finite_list(values: np.ndarray) -> list[float | None]:
    return [float(v) if math.isfinite(float(v)) else None for v in np.asarray(values, dtype=np.float64).ravel()]


def describe_spaces(env: gym.Env, objective_names: list[str]) -> dict[str, Any]:
    obs_space = env.observation_space
    if not isinstance(obs_space, gym.spaces.Box):
        raise TypeError(f"PCN needs a Box observation space, got {obs_space}")
    act = env.action_space
    action: dict[str, Any]
    if isinstance(act, gym.spaces.Box):
        action = {
            "type": "box",
            "shape": list(act.shape),
            "low": _finite_list(act.low),
            "high": _finite_list(act.high),
        }
    elif isinstance(act, gym.spaces.Discrete):
        action = {"type": "discrete", "n": int(act.n)}
    else:
        raise TypeError(f"unsupported action space {act}")
    reward_dim = int(env.unwrapped.reward_space.shape[0])  # type: ignore[attr-defined]
    return {
        "observation": {"type": "box", "shape": list(obs_space.shape)},
        "action": action,
        "reward_dim": reward_dim,
        "objective_names": objective_names,
    }


def _versions() -> dict[str, str]:
    out = {}
    for name in ("pcn-explorer", "torch", "gymnasium", "mo-gymnasium", "numpy", "safetensors"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "unknown"
    return out


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def save_checkpoint(
    path: str | Path,
    model: PCNModel,
    meta: dict[str, Any],
    front_points: list[dict[str, Any]],
) -> Path:
    """Write the checkpoint folder atomically. `meta` holds every CheckpointMeta field but the
    format version, model, versions, creation time and weights hash, which are filled in here."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        staging.chmod(0o755)  # mkdtemp's 0700 would hide the checkpoint from a server run by another user
        weights = staging / WEIGHTS_FILE
        state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
        save_file(state, str(weights), metadata={"format": "pt", "pcn_format_version": str(FORMAT_VERSION)})
        full_meta = {
            **meta,
            "format_version": FORMAT_VERSION,
            "model": model.spec.to_dict(),
            "versions": _versions(),
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "weights_sha256": _sha256(weights),
        }
        CheckpointMeta.model_validate(full_meta)  # never write what could not be read back
        front = FrontFile.model_validate({"format_version": FORMAT_VERSION, "points": front_points})
        (staging / META_FILE).write_text(json.dumps(full_meta, indent=2, allow_nan=False))
        (staging / FRONT_FILE).write_text(json.dumps(front.model_dump(), indent=1, allow_nan=False))
        if target.exists():
            retired = target.with_name(f".{target.name}.old-{int(time.time() * 1e6)}")
            os.replace(target, retired)
            os.replace(staging, target)
            shutil.rmtree(retired, ignore_errors=True)
        else:
            os.replace(staging, target)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return target


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise CheckpointError(f"{path}: file is missing")
    size = path.stat().st_size
    if size > MAX_JSON_BYTES:
        raise CheckpointError(f"{path}: {size} bytes is larger than the {MAX_JSON_BYTES} allowed")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path}: not valid JSON ({exc})") from None


def _validation_message(path: Path, exc: ValidationError) -> str:
    first = exc.errors()[0]
    field = ".".join(str(part) for part in first["loc"]) or "(top level)"
    more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    return f"{path}: field '{field}': {first['msg']}{more}"


def read_meta(path: str | Path) -> CheckpointMeta:
    """Validated checkpoint.json of a checkpoint folder (cheap: no weights read)."""
    meta_path = Path(path) / META_FILE
    try:
        return CheckpointMeta.model_validate(_read_json(meta_path))
    except ValidationError as exc:
        raise CheckpointError(_validation_message(meta_path, exc)) from None


def read_front(path: str | Path, reward_dim: int) -> FrontFile:
    front_path = Path(path) / FRONT_FILE
    try:
        front = FrontFile.model_validate(_read_json(front_path))
    except ValidationError as exc:
        raise CheckpointError(_validation_message(front_path, exc)) from None
    for i, point in enumerate(front.points):
        vectors = [point.desired_return, point.achieved_return, *point.achieved_returns]
        if any(len(v) != reward_dim for v in vectors):
            raise CheckpointError(f"{front_path}: field 'points.{i}': return vectors need {reward_dim} values")
        if not all(math.isfinite(x) for v in vectors for x in v):
            raise CheckpointError(f"{front_path}: field 'points.{i}': values must be finite")
    return front


def _check_consistency(meta_path: Path, meta: CheckpointMeta) -> None:
    spec, spaces = meta.model, meta.spaces
    d = spec.reward_dim
    checks = [
        ("spaces.reward_dim", spaces.reward_dim == d, f"must equal model.reward_dim ({d})"),
        ("spaces.objective_names", len(spaces.objective_names) == d, f"needs {d} names"),
        ("scaling_factor", len(meta.scaling_factor) == d + 1, f"needs {d + 1} values"),
        ("max_return", len(meta.max_return) == d, f"needs {d} values"),
        ("ref_point", len(meta.ref_point) == d, f"needs {d} values"),
        (
            "spaces.observation.shape",
            math.prod(spaces.observation.shape) == spec.obs_dim,
            f"must hold model.obs_dim ({spec.obs_dim}) values",
        ),
    ]
    action = spaces.action
    if isinstance(action, BoxInfo):
        checks.append(
            (
                "spaces.action.shape",
                math.prod(action.shape) == spec.action_dim and spec.continuous,
                f"must hold model.action_dim ({spec.action_dim}) values of a continuous model",
            )
        )
        for name, bound in (("low", action.low), ("high", action.high)):
            checks.append(
                (
                    f"spaces.action.{name}",
                    bound is None or len(bound) == spec.action_dim,
                    f"needs {spec.action_dim} values",
                )
            )
    else:
        checks.append(
            (
                "spaces.action.n",
                action.n == spec.action_dim and not spec.continuous,
                f"must equal model.action_dim ({spec.action_dim}) of a discrete model",
            )
        )
    for field, ok, why in checks:
        if not ok:
            raise CheckpointError(f"{meta_path}: field '{field}': {why}")


def _bounds(meta: CheckpointMeta) -> tuple[np.ndarray | None, np.ndarray | None]:
    action = meta.spaces.action
    if not isinstance(action, BoxInfo) or action.low is None or action.high is None:
        return None, None
    if any(v is None for v in action.low + action.high):
        return None, None
    return np.array(action.low, dtype=np.float32), np.array(action.high, dtype=np.float32)


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Load and validate a checkpoint folder; raises CheckpointError on anything wrong."""
    folder = Path(path)
    if not folder.is_dir():
        raise CheckpointError(f"{folder}: not a checkpoint folder")
    meta = read_meta(folder)
    meta_path = folder / META_FILE
    _check_consistency(meta_path, meta)
    front = read_front(folder, meta.model.reward_dim)

    weights_path = folder / WEIGHTS_FILE
    if not weights_path.is_file():
        raise CheckpointError(f"{weights_path}: file is missing")
    if weights_path.stat().st_size > MAX_WEIGHTS_BYTES:
        raise CheckpointError(f"{weights_path}: larger than the {MAX_WEIGHTS_BYTES} bytes allowed")
    if _sha256(weights_path) != meta.weights_sha256:
        raise CheckpointError(
            f"{weights_path}: sha256 does not match checkpoint.json field 'weights_sha256' (truncated or replaced file)"
        )
    try:
        state = load_file(str(weights_path))  # safetensors: parses a header and raw tensors, runs no code
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"{weights_path}: not a readable safetensors file ({exc})") from None

    spec = ModelSpec(**meta.model.model_dump())
    low, high = _bounds(meta)
    model = PCNModel(spec, np.array(meta.scaling_factor, dtype=np.float32), low, high)
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        raise CheckpointError(f"{weights_path}: tensors missing {missing} or unexpected {unexpected}")
    for name, tensor in expected.items():
        if tuple(state[name].shape) != tuple(tensor.shape):
            raise CheckpointError(
                f"{weights_path}: tensor '{name}' has shape {tuple(state[name].shape)}, "
                f"checkpoint.json implies {tuple(tensor.shape)}"
            )
        if state[name].dtype != tensor.dtype:
            raise CheckpointError(
                f"{weights_path}: tensor '{name}' has dtype {state[name].dtype}, expected {tensor.dtype}"
            )
        if not torch.isfinite(state[name]).all():
            raise CheckpointError(f"{weights_path}: tensor '{name}' holds NaN or infinite values")
    model.load_state_dict(state, strict=True)
    policy = Policy(model, np.array(meta.max_return, dtype=np.float32), low, high)
    return Checkpoint(path=folder, meta=meta, front=front, policy=policy)
