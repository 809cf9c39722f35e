"""Checkpoints: a folder with model.safetensors, checkpoint.json and front.json.

A checkpoint is data: tensors in safetensors (never pickle), everything needed to rebuild the
network and its environment in JSON, and the learned front. Saving writes a temporary folder and
renames it into place, so a reader never sees half a checkpoint; replacing an existing checkpoint
swaps the two folders in one atomic rename where the kernel offers it, and a save killed half-way
is recovered or cleaned up by the next save or listing (`recover_interrupted_saves`). Loading checks
sizes, the format version, every field (pydantic), that the environment id is registered and has no
module part and that its keyword arguments are plain data (`agent.envs`), the weights' sha256, and
every tensor's name, dtype and shape against the safetensors header before anything is allocated;
it raises `CheckpointError` naming the file and the field. Nothing in a checkpoint chooses code.
"""

from __future__ import annotations

import ctypes
import errno
import hashlib
import json
import math
import os
import re
import secrets
import shutil
import struct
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
from torch.overrides import TorchFunctionMode

from agent.envs import require_registered_env_id, require_safe_env_kwargs
from agent.model import MAX_COMMAND_FEATURES, ModelSpec, PCNModel, Policy

FORMAT_VERSION = 3
"""Version 2 added the action head (`model.action_head`, `action_bins`, `action_components`) and observation
normalisation (`model.normalize_observations`, tensors `obs_shift` and `obs_scale`); version 3 the command
features (`model.command_features`, `command_feature_scale`, tensors `command_shift`, `command_scale` and
`command_frequencies`)."""
READABLE_FORMAT_VERSIONS = (1, 2, 3)
WEIGHTS_FILE = "model.safetensors"
META_FILE = "checkpoint.json"
FRONT_FILE = "front.json"
MAX_JSON_BYTES = 8 * 1024 * 1024
MAX_WEIGHTS_BYTES = 512 * 1024 * 1024
MAX_DIM = 100_000
MAX_HIDDEN = 8192
#: Most parameters (weights and buffers) a checkpoint's declared model may have: 256 MB of float32.
MAX_PARAMETERS = 64_000_000
MAX_HEADER_BYTES = 1024 * 1024


class CheckpointError(ValueError):
    """A checkpoint folder that cannot be loaded; the message names the file and the field."""


def _known_format_version(value: int) -> int:
    if value not in READABLE_FORMAT_VERSIONS:
        raise ValueError(
            f"unknown format_version {value}; this pcn-explorer reads versions {list(READABLE_FORMAT_VERSIONS)}"
        )
    return value


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class EnvInfo(_Strict):
    id: str = Field(min_length=1, max_length=200)
    kwargs: dict[str, Any] = Field(default_factory=dict)

    # The id and kwargs reach gymnasium.make: only registered ids without a module part, and kwargs
    # that are plain numbers and lists, so a checkpoint cannot import or run anything.
    _registered_id = field_validator("id")(require_registered_env_id)
    _plain_kwargs = field_validator("kwargs")(require_safe_env_kwargs)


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
    # format 2: the action head; a version-1 checkpoint has the regression head
    action_head: Literal["mse", "bins", "mixture"] = "mse"
    action_bins: int = Field(default=0, ge=0, le=1024)
    action_components: int = Field(default=0, ge=0, le=64)
    quantized: bool = False
    normalize_observations: bool = False
    # format 3: random Fourier features of the command; earlier checkpoints have none
    command_features: int = Field(default=0, ge=0, le=MAX_COMMAND_FEATURES)
    command_feature_scale: float = Field(default=0.0, ge=0, le=1000, allow_inf_nan=False)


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
        """A fresh environment like the one the checkpoint was trained on (id and kwargs checked
        again here: a CheckpointMeta may have been built without validation). An environment
        that cannot be made from them (a keyword it does not take, a missing dependency) raises
        CheckpointError naming the checkpoint folder (not its path) and the field."""
        kwargs = require_safe_env_kwargs(self.meta.env.kwargs)
        env_id = require_registered_env_id(self.meta.env.id)
        if render_mode is not None:
            kwargs["render_mode"] = render_mode
        try:
            return gym.make(env_id, **kwargs)
        except Exception as exc:
            reason = (str(exc).splitlines() or [""])[0][:300]
            raise CheckpointError(
                f"{self.path.name}/{META_FILE}: field 'env': {env_id} cannot be made ({type(exc).__name__}: {reason})"
            ) from exc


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
    recover_interrupted_saves(target.parent, target.name)
    staging = _sibling(target, "tmp")
    staging.mkdir()
    try:
        staging.chmod(0o755)  # readable by a server run by another user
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
        _finish(staging, target, full_meta, front)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return target


def _finish(staging: Path, target: Path, meta: dict[str, Any], front: FrontFile) -> None:
    """Write checkpoint.json and front.json into the staging folder (weights already there), make the
    files readable by others and durable, and put the folder at `target`."""
    (staging / META_FILE).write_text(json.dumps(meta, indent=2, allow_nan=False))
    (staging / FRONT_FILE).write_text(json.dumps(front.model_dump(), indent=1, allow_nan=False))
    for name in (WEIGHTS_FILE, META_FILE, FRONT_FILE):
        (staging / name).chmod(0o644)  # safetensors writes 0600; the folder is meant to be shared
    _durable(staging)
    _move_into_place(staging, target)


def rewrite_front(path: str | Path, front_points: list[dict[str, Any]], metrics: dict[str, float | None]) -> Path:
    """Replace a saved checkpoint's front and the metrics in its checkpoint.json, keeping the weights,
    the commands and every other field: the front re-evaluated by the code of the day (`pcn eval
    --rewrite-front`), so a click on a dot replays that dot. The points must ask exactly the saved
    commands, in order. Atomic as `save_checkpoint` is: a reader finds the old folder or the new one."""
    target = Path(path)
    meta = read_meta(target)
    old = read_front(target, meta.spaces.reward_dim)
    front = FrontFile.model_validate({"format_version": old.format_version, "points": front_points})
    asked = [(tuple(p.desired_return), p.desired_horizon) for p in old.points]
    if asked != [(tuple(p.desired_return), p.desired_horizon) for p in front.points]:
        raise ValueError(f"{target}: the new front must ask the saved front's commands, in order")
    raw = _read_json(target / META_FILE)
    raw["metrics"] = metrics
    CheckpointMeta.model_validate(raw)
    recover_interrupted_saves(target.parent, target.name)
    staging = _sibling(target, "tmp")
    shutil.copytree(target, staging)
    try:
        _finish(staging, target, raw, front)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return target


# A save in progress or cut short leaves hidden siblings of the target, named with the saving
# process's id: `.<name>.tmp-<pid>-<hex>` (being written, or the old copy after a swap) and
# `.<name>.old-<pid>-<hex>` (the old copy between the two renames where no swap is offered).
_LEFTOVER = re.compile(r"^\.(?P<name>.+)\.(?P<kind>tmp|old)-(?P<pid>\d{1,10})-[0-9a-f]{8}$")
# What saves before these names left: `.<name>.old-<microseconds>` (mkdtemp folders are not
# recognisable, so they are left alone).
_LEGACY_OLD = re.compile(r"^\.(?P<name>.+)\.old-(?P<stamp>\d{16,})$")
_LEGACY_GRACE_SECONDS = 600.0
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _sibling(target: Path, kind: str) -> Path:
    return target.with_name(f".{target.name}.{kind}-{os.getpid()}-{secrets.token_hex(4)}")


def _durable(folder: Path) -> None:
    """fsync the folder's files and the folder, so a crash right after the rename cannot leave a
    renamed folder whose files are empty."""
    for child in folder.iterdir():
        with child.open("rb") as handle:
            os.fsync(handle.fileno())
    descriptor = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def _exchange(first: Path, second: Path) -> bool:
    """Swap two paths in one atomic rename (Linux renameat2 RENAME_EXCHANGE); False where the
    C library, kernel or file system does not offer it."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    renameat2.restype = ctypes.c_int
    if renameat2(_AT_FDCWD, os.fsencode(first), _AT_FDCWD, os.fsencode(second), _RENAME_EXCHANGE) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EPERM):
        return False
    raise OSError(code, os.strerror(code), str(second))


def _move_into_place(staging: Path, target: Path) -> None:
    """Put the finished `staging` folder at `target`, so a reader finds either the old or the new one."""
    if not target.exists():
        os.replace(staging, target)
    elif _exchange(staging, target):
        shutil.rmtree(staging, ignore_errors=True)  # now the old copy; a kill here leaves a .tmp- leftover
    else:
        # Two renames: a kill between them leaves no target and the old copy as `.old-<pid>-...`,
        # which recover_interrupted_saves moves back.
        retired = _sibling(target, "old")
        os.replace(target, retired)
        os.replace(staging, target)
        shutil.rmtree(retired, ignore_errors=True)


def _process_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True  # another thread of this process may be saving
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    except OverflowError:
        return False
    return True


def recover_interrupted_saves(folder: str | Path, name: str | None = None) -> list[str]:
    """Clean up after saves into `folder` (of checkpoint `name`, or of every one) whose process is
    gone: an old copy whose checkpoint is missing is moved back, every other leftover is deleted.
    Returns what was done, one line per leftover. A live process's leftovers are not touched."""
    folder = Path(folder)
    done: list[str] = []
    try:
        entries = [entry for entry in os.scandir(folder) if entry.name.startswith(".")]
    except OSError:
        return done
    for entry in entries:
        match = _LEFTOVER.fullmatch(entry.name)
        if match is not None:
            if _process_alive(int(match["pid"])):
                continue
            kind = match["kind"]
        else:
            match = _LEGACY_OLD.fullmatch(entry.name)
            if match is None or time.time() - int(match["stamp"]) / 1e6 < _LEGACY_GRACE_SECONDS:
                continue
            kind = "old"
        if name is not None and match["name"] != name:
            continue
        target, leftover = folder / match["name"], Path(entry.path)
        try:
            if kind == "old" and not os.path.lexists(target) and (leftover / META_FILE).is_file():
                os.replace(leftover, target)
                done.append(f"restored {target.name} from {leftover.name}")
            else:
                shutil.rmtree(leftover)
                done.append(f"removed {leftover.name}")
        except OSError as exc:
            done.append(f"could not clean up {leftover.name}: {exc}")
    return done


def _read_json(path: Path) -> Any:
    if not path.is_file():
        raise CheckpointError(f"{path}: file is missing")
    size = path.stat().st_size
    if size > MAX_JSON_BYTES:
        raise CheckpointError(f"{path}: {size} bytes is larger than the {MAX_JSON_BYTES} allowed")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except RecursionError:
        raise CheckpointError(f"{path}: not valid JSON (nested too deeply)") from None
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError, an integer past Python's digit limit
        raise CheckpointError(f"{path}: not valid JSON ({str(exc).splitlines()[0][:200]})") from None
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot be read ({exc.strerror or type(exc).__name__})") from None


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


_SAFETENSORS_DTYPES = {
    torch.float64: "F64",
    torch.float32: "F32",
    torch.float16: "F16",
    torch.bfloat16: "BF16",
    torch.int64: "I64",
    torch.int32: "I32",
    torch.int16: "I16",
    torch.int8: "I8",
    torch.uint8: "U8",
    torch.bool: "BOOL",
}


class _FactoriesOnMeta(TorchFunctionMode):
    """Makes tensor factories (how layers allocate their weights) allocate on the meta device:
    shapes and dtypes without memory. Not `torch.device("meta")`: arithmetic on meta tensors (the
    model's small buffers are computed) imports torch._dynamo, seconds on first use. Buffers made
    from numpy stay on the CPU; their size is bounded by the spec's dimensions."""

    _FACTORIES = frozenset({torch.empty, torch.zeros, torch.ones, torch.full, torch.rand, torch.randn})

    def __torch_function__(
        self, func: Any, types: Any, args: tuple[Any, ...] = (), kwargs: dict[str, Any] | None = None
    ) -> Any:
        kwargs = dict(kwargs or {})
        if func in self._FACTORIES:
            kwargs["device"] = "meta"
        return func(*args, **kwargs)


def expected_tensors(
    spec: ModelSpec, scaling_factor: np.ndarray, low: np.ndarray | None, high: np.ndarray | None
) -> dict[str, tuple[str, tuple[int, ...]]]:
    """Name -> (safetensors dtype, shape) of every tensor the model of `spec` holds, found by
    building it with its layers' weights on torch's meta device (no memory for them, whatever head
    the spec names). Raises CheckpointError first if the spec's smallest possible network (its
    state embedding, one hidden layer and its output layer) is already past MAX_PARAMETERS."""
    hidden = spec.hidden_dim
    smallest = spec.obs_dim * hidden + hidden * hidden + hidden * int(getattr(spec, "output_dim", spec.action_dim))
    if smallest > MAX_PARAMETERS:
        raise CheckpointError(f"declares at least {smallest:,} parameters; at most {MAX_PARAMETERS:,} are allowed")
    try:
        with _FactoriesOnMeta():
            model = PCNModel(spec, scaling_factor, low, high)
    except RuntimeError:  # a head that computes with its own weights: all on the meta device (slower)
        with torch.device("meta"):
            model = PCNModel(spec, scaling_factor, low, high)
    return {
        name: (_SAFETENSORS_DTYPES.get(tensor.dtype, str(tensor.dtype)), tuple(tensor.shape))
        for name, tensor in model.state_dict().items()
    }


def _read_header(weights_path: Path) -> dict[str, Any]:
    """The JSON header of a safetensors file (its first 8 bytes give its length), without the tensors."""
    try:
        with weights_path.open("rb") as handle:
            prefix = handle.read(8)
            if len(prefix) != 8:
                raise CheckpointError(f"{weights_path}: not a safetensors file (shorter than its header)")
            (length,) = struct.unpack("<Q", prefix)
            if length > MAX_HEADER_BYTES:
                raise CheckpointError(f"{weights_path}: safetensors header of {length} bytes is too large")
            header = json.loads(handle.read(length))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
        if isinstance(exc, CheckpointError):
            raise
        raise CheckpointError(f"{weights_path}: not a readable safetensors file ({type(exc).__name__})") from None
    if not isinstance(header, dict):
        raise CheckpointError(f"{weights_path}: safetensors header is not an object")
    header.pop("__metadata__", None)
    return header


def _check_header(weights_path: Path, meta_path: Path, expected: dict[str, tuple[str, tuple[int, ...]]]) -> None:
    """Refuse a model too large to build, and weights whose header disagrees with checkpoint.json,
    before any tensor is allocated."""
    parameters = sum(math.prod(shape) for _, shape in expected.values())
    if parameters > MAX_PARAMETERS:
        raise CheckpointError(
            f"{meta_path}: field 'model': declares {parameters:,} parameters; at most {MAX_PARAMETERS:,} are allowed"
        )
    header = _read_header(weights_path)
    missing = sorted(set(expected) - set(header))
    unexpected = sorted(set(header) - set(expected))
    if missing or unexpected:
        raise CheckpointError(f"{weights_path}: tensors missing {missing} or unexpected {unexpected}")
    for name, (dtype, shape) in expected.items():
        info = header[name]
        declared = info.get("shape") if isinstance(info, dict) else None
        if not isinstance(declared, list) or tuple(declared) != shape:
            raise CheckpointError(
                f"{weights_path}: tensor '{name}' has shape {declared}, checkpoint.json implies {shape}"
            )
        if info.get("dtype") != dtype:
            raise CheckpointError(f"{weights_path}: tensor '{name}' has dtype {info.get('dtype')}, expected {dtype}")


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
        spec = ModelSpec(**meta.model.model_dump())
    except ValueError as exc:
        raise CheckpointError(f"{meta_path}: field 'model': {exc}") from None
    low, high = _bounds(meta)
    scaling_factor = np.array(meta.scaling_factor, dtype=np.float32)
    try:
        expected = expected_tensors(spec, scaling_factor, low, high)
    except CheckpointError as exc:
        raise CheckpointError(f"{meta_path}: field 'model': {exc}") from None
    _check_header(weights_path, meta_path, expected)
    try:
        state = load_file(str(weights_path))  # safetensors: parses a header and raw tensors, runs no code
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"{weights_path}: not a readable safetensors file ({exc})") from None
    for name, tensor in state.items():
        if not torch.isfinite(tensor).all():
            raise CheckpointError(f"{weights_path}: tensor '{name}' holds NaN or infinite values")
    model = PCNModel(spec, scaling_factor, low, high)  # only now: its size is the file's, bounded above
    model.load_state_dict(state, strict=True)
    policy = Policy(model, np.array(meta.max_return, dtype=np.float32), low, high)
    return Checkpoint(path=folder, meta=meta, front=front, policy=policy)
