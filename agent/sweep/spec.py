"""The sweep file, parsed and validated without Ray (the format: the docstring of agent/sweep/).

Every mistake is a `SweepError` naming the file and the key; `pcn sweep` shows it as one line.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agent.config import PCNConfig, preset_config

BUNDLED_SWEEPS = Path(__file__).resolve().parent.parent / "presets" / "sweeps"
RESERVED_FIELDS = {"env_id": "env", "seed": "seeds", "total_timesteps": "steps", "torch_threads": "cpus_per_trial"}
MINIMISED_METRICS = frozenset({"igd", "additive_epsilon", "maximum_utility_loss", "sparsity"})
RANGE_KEYS = frozenset({"low", "high", "log"})


class SweepError(ValueError):
    """A sweep that cannot run as given (a mistake in its file, a cluster that cannot be joined, ...)."""


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep file."""

    name: str
    env: str
    steps: int | None = None
    seeds: list[int] = field(default_factory=lambda: [0])
    search: str = "grid"
    num_samples: int = 1
    search_seed: int = 0
    metric: str = "eval/hypervolume"
    mode: str = "max"
    cpus_per_trial: int = 1
    params: dict[str, Any] = field(default_factory=dict)
    fixed: dict[str, Any] = field(default_factory=dict)

    @property
    def metric_name(self) -> str:
        """The indicator's name in a trial's evaluation (the metric without its `eval/` prefix)."""
        return self.metric.removeprefix("eval/")

    def num_trials(self) -> int:
        configurations = math.prod(len(v) for v in self.params.values()) if self.search == "grid" else self.num_samples
        return configurations * len(self.seeds)

    def base_config(self) -> dict[str, Any]:
        """The PCNConfig fields every trial shares (before the searched ones and the seed)."""
        values: dict[str, Any] = {"env_id": self.env, **self.fixed, "torch_threads": self.cpus_per_trial}
        if self.steps is not None:
            values["total_timesteps"] = self.steps
        return values

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


SWEEP_KEYS = frozenset(f.name for f in dataclasses.fields(SweepSpec))


def resolve_sweep_path(text: str) -> Path:
    """A sweep file given by path, or by the name of a bundled sweep (`pcn sweep tiny-ccdst`)."""
    path = Path(text)
    if path.is_file():
        return path
    bundled = BUNDLED_SWEEPS / f"{text}.yaml"
    if bundled.is_file():
        return bundled
    names = ", ".join(sorted(p.stem for p in BUNDLED_SWEEPS.glob("*.yaml")))
    raise SweepError(f"{text}: no such sweep file, nor a bundled sweep (bundled: {names})")


def load_sweep(path: Path, name: str | None = None) -> SweepSpec:
    """Parse and validate a sweep file; every mistake is a SweepError naming the file and the key."""
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise SweepError(f"{path}: not a readable YAML file ({exc})") from None
    if not isinstance(data, dict):
        raise SweepError(f"{path}: expected a mapping with at least `env` and `params`")
    unknown = sorted(set(data) - SWEEP_KEYS)
    if unknown:
        raise SweepError(f"{path}: unknown keys {unknown}; known: {sorted(SWEEP_KEYS)}")
    if "env" not in data:
        raise SweepError(f"{path}: `env` is required")
    search = _choice(path, "search", data.get("search", "grid"), ("grid", "random"))
    metric = str(data.get("metric", "eval/hypervolume"))
    if not metric.startswith("eval/") or metric == "eval/":
        raise SweepError(f"{path}: `metric` must be eval/<indicator> (e.g. eval/hypervolume), got {metric!r}")
    params, fixed = _fields(
        path, search, _mapping(path, "params", data.get("params")), _mapping(path, "fixed", data.get("fixed"))
    )
    steps = data.get("steps")
    spec = SweepSpec(
        name=str(name or data.get("name") or path.stem),
        env=str(data["env"]),
        steps=None if steps is None else _integer(path, "steps", steps),
        seeds=_seeds(path, data.get("seeds", [0])),
        search=search,
        num_samples=_integer(path, "num_samples", data.get("num_samples", 1)),
        search_seed=_integer(path, "search_seed", data.get("search_seed", 0), minimum=0),
        metric=metric,
        mode=_choice(path, "mode", data.get("mode", _default_mode(metric)), ("max", "min")),
        cpus_per_trial=_integer(path, "cpus_per_trial", data.get("cpus_per_trial", 1)),
        params=params,
        fixed=fixed,
    )
    _check_values(path, spec)
    return spec


def _default_mode(metric: str) -> str:
    return "min" if metric.removeprefix("eval/") in MINIMISED_METRICS else "max"


def _integer(path: Path, key: str, value: Any, minimum: int = 1) -> int:
    if isinstance(value, float) and value.is_integer():
        value = int(value)  # YAML reads 1e5 as a float
    if not isinstance(value, int) or isinstance(value, bool) or value < minimum:
        raise SweepError(f"{path}: `{key}` must be an integer >= {minimum}, got {value!r}")
    return value


def _seeds(path: Path, value: Any) -> list[int]:
    values = value if isinstance(value, list) else [value]
    seeds = [_integer(path, "seeds", v, minimum=0) for v in values]
    if not seeds or len(set(seeds)) != len(seeds):
        raise SweepError(f"{path}: `seeds` must be a non-empty list of distinct integers, got {value!r}")
    return seeds


def _choice(path: Path, key: str, value: Any, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise SweepError(f"{path}: `{key}` must be one of {list(allowed)}, got {value!r}")
    return str(value)


def _mapping(path: Path, key: str, value: Any) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise SweepError(f"{path}: `{key}` must be a mapping of PCNConfig fields")
    return dict(value)


def _fields(
    path: Path, search: str, params: dict[str, Any], fixed: dict[str, Any]
) -> tuple[dict[str, Any], dict[str, Any]]:
    """`params` and `fixed` with their names checked against PCNConfig and numbers of the field's type."""
    known = {f.name for f in dataclasses.fields(PCNConfig)}
    types = typing.get_type_hints(PCNConfig)
    overlap = sorted(set(params) & set(fixed))
    if overlap:
        raise SweepError(f"{path}: {overlap} are both searched (params) and fixed")
    for section, values in (("params", params), ("fixed", fixed)):
        for name in values:
            if name in RESERVED_FIELDS:
                raise SweepError(f"{path}: {section}.{name}: set it with the top-level `{RESERVED_FIELDS[name]}`")
            if name not in known:
                raise SweepError(f"{path}: {section}.{name}: not a PCNConfig field; known: {sorted(known)}")
    checked_params = {n: _check_param(path, search, n, types[n], v) for n, v in params.items()}
    checked_fixed = {n: _coerce(path, f"fixed.{n}", types[n], v) for n, v in fixed.items()}
    return checked_params, checked_fixed


def _check_values(path: Path, spec: SweepSpec) -> None:
    """Every searched value, on its own on top of the fixed fields, makes a valid PCNConfig."""
    for name, value in _config_probes(spec):
        try:
            trial_pcn_config({**spec.base_config(), **({name: value} if name else {})})
        except (TypeError, ValueError) as exc:
            where = f"params.{name} = {value!r}" if name else "fixed"
            raise SweepError(f"{path}: {where}: {exc}") from None


def _check_param(path: Path, search: str, name: str, hint: Any, value: Any) -> Any:
    """A searched field's values: a non-empty list, or for random search a {low, high, log} range."""
    where = f"params.{name}"
    if isinstance(value, list):
        if not value:
            raise SweepError(f"{path}: {where}: the list of values is empty")
        return [_coerce(path, where, hint, v) for v in value]
    if isinstance(value, dict) and search == "random":
        if set(value) - RANGE_KEYS or not {"low", "high"} <= set(value):
            raise SweepError(f"{path}: {where}: a range is {{low, high, log}}, got {value!r}")
        if hint not in (int, float):
            raise SweepError(f"{path}: {where}: ranges need a numeric field")
        low, high = _coerce(path, where, hint, value["low"]), _coerce(path, where, hint, value["high"])
        log = value.get("log", False)
        if not isinstance(log, bool) or not low < high or (log and low <= 0):
            raise SweepError(f"{path}: {where}: need low < high (and low > 0 with log: true), got {value!r}")
        return {"low": low, "high": high, "log": log}
    allowed = "a list of values or a {low, high, log} range" if search == "random" else "a list of values"
    raise SweepError(f"{path}: {where}: expected {allowed} (a single value belongs in `fixed`), got {value!r}")


def _coerce(path: Path, where: str, hint: Any, value: Any) -> Any:
    """Numbers as the field's type: YAML reads `1e-3` as a string and `1e5` as a float."""
    if hint is float and not isinstance(value, bool):
        try:
            return float(value)
        except (TypeError, ValueError):
            raise SweepError(f"{path}: {where}: expected a number, got {value!r}") from None
    if hint is int and not isinstance(value, bool):
        number = value
        if isinstance(value, str | float):
            try:
                number = float(value)
            except ValueError:
                number = None
        if isinstance(number, float) and number.is_integer():
            return int(number)
        if not isinstance(number, int):
            raise SweepError(f"{path}: {where}: expected an integer, got {value!r}")
    return value


def _config_probes(spec: SweepSpec) -> Iterator[tuple[str | None, Any]]:
    """The fixed fields alone, then each searched value on its own (range ends for ranges)."""
    yield None, None
    for name, value in spec.params.items():
        for probe in [value["low"], value["high"]] if isinstance(value, dict) else value:
            yield name, probe


def first_trial_config(spec: SweepSpec) -> dict[str, Any]:
    """The PCNConfig fields of one trial, for checking before Ray starts that a trainer can be built."""
    values = {n: (v["low"] if isinstance(v, dict) else v[0]) for n, v in spec.params.items()}
    return {**spec.base_config(), **values, "seed": spec.seeds[0]}


def trial_pcn_config(trial_config: dict[str, Any]) -> PCNConfig:
    """A trial's full PCNConfig: the environment's preset with the trial's fields on top."""
    values = dict(trial_config)
    return preset_config(values.pop("env_id"), **values)
