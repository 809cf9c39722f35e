"""The result files of `pcn compare`, one schema for the side that writes them and those that read them.

A result is one JSON file, `<folder>/<env>/<algorithm>-seed<k>.json`: an algorithm's evaluated
front on one environment and seed, with its indicators, learning curve, timings, hyperparameters
and the command that produced it. `pcn compare` writes them (`write_result`); the dashboard's
baselines endpoint and bench/report.py read them (`read_result`, `read_results`). This module
imports nothing heavier than pydantic, so a reader does not load the comparison harness.

Non-finite numbers are written as null (JSON has no NaN); a reader accepts NaN and infinities too,
since older files and hand-written ones may hold them, and passes them on as floats.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

logger = logging.getLogger(__name__)

RESULT_FORMAT_VERSION: Literal[1] = 1
MAX_RESULT_BYTES = 4 * 1024 * 1024
"""Larger files are refused: a result holds at most a few thousand points."""

ALGORITHM_LABELS = {
    "pcn": "pcn-explorer PCN",
    "morl-pcn": "morl-baselines PCN",
    "capql": "CAPQL",
    "pgmorl": "PGMORL",
    "pcn-sampled": "pcn-explorer PCN, +100 sampled commands",
    "morl-pcn-sampled": "morl-baselines PCN, +100 sampled commands",
    "morl-pcn-best": "morl-baselines PCN, keeping its best evaluation",
    # this PCN with the presets of 2026-12-13 (the regression head everywhere): the "pcn" files of then
    "pcn-first": "pcn-explorer PCN, the first presets (2026-12-13: the regression head)",
    # the lander at the landing target's budget (`pcn compare --steps 300000`, filed under these names)
    "pcn-300k": "pcn-explorer PCN, 300k steps, evaluating every 20,000 (the lander preset until 2026-12-24)",
    "pcn-300k-ev10": "pcn-explorer PCN, 300k steps, evaluating every 10,000, a fresh draw every step",
    "pcn-300k-hold16": "pcn-explorer PCN, 300k steps, every 10,000, the draw held 16 steps (a preset of 2026-12-24)",
    "pcn-300k-feedback16": "pcn-explorer PCN, 300k steps, every 10,000, feedback policies 16 steps each (2026-12-24)",
    "pcn-300k-features": "pcn-explorer PCN, 300k steps, every 10,000, command features and polishing (2026-12-25)",
    "pcn-300k-ladder": "pcn-explorer PCN, 300k steps, every 10,000, features, polishing, noise ladder (the preset)",
    "capql-300k": "CAPQL, 300k steps",
    # the lander presets since 2026-12-25 at the comparison's 100k (the "pcn" lander files are the 2026-12-21 preset's)
    "pcn-100k-features": "pcn-explorer PCN, command features and polishing (a lander preset of 2026-12-25)",
    "pcn-100k-ladder": "pcn-explorer PCN, features, polishing and the noise ladder (the lander preset now)",
    "morl-pcn-300k": "morl-baselines PCN, 300k steps",
    # CAPQL again once every generator it draws from is seeded (2026-12-22): a run that repeats
    "capql-seeded": "CAPQL, every generator seeded (2026-12-22)",
    # variants of this PCN's preset (`pcn compare --pcn-set ... --name NAME`)
    "pcn-norm": "pcn-explorer PCN, normalised observations, a quarter of each batch from the front",
    "pcn-norm-binsq": "pcn-explorer PCN, as pcn-norm with the quantized bins head",
    "pcn-polish": "pcn-explorer PCN, as pcn-norm, 500 polishing steps on the front before each evaluation",
    "pcn-polish2k": "pcn-explorer PCN, as pcn-norm, 2,000 polishing steps on the front before each evaluation",
    "pcn-polish2k-kf": "pcn-explorer PCN, as pcn-polish2k, keeping the most faithful evaluation near the best",
    "pcn-polish-binsq": "pcn-explorer PCN, as pcn-polish with the quantized bins head",
    "pcn-greedy10": "pcn-explorer PCN, 10 of each iteration's 50 episodes greedy",
    "pcn-greedy2": "pcn-explorer PCN, 2 of each iteration's 10 episodes greedy",
    "pcn-greedy3": "pcn-explorer PCN, 3 of each iteration's 10 episodes greedy",
}
"""What the dashboard and the reports call each algorithm of `pcn compare`."""

Number = float | None
"""A float, or null where it was not finite."""


class ResultError(ValueError):
    """A result file that cannot be read, with the file and the field named."""


class _Record(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ResultPoint(_Record):
    """One evaluated policy: what it achieved, and what it was asked (a command for the PCNs, a
    weight vector for CAPQL, an archive member and its weights for PGMORL)."""

    member: int | None = None
    weight: list[Number] | None = None
    desired_return: list[Number] | None = None
    desired_horizon: Number = None
    achieved_returns: list[list[Number]] | None = Field(default=None, description="every rollout's return")
    achieved_return: list[Number] = Field(min_length=1)
    length: int | float


class ResultFile(_Record):
    """One `pcn compare` result."""

    format_version: Literal[1] = RESULT_FORMAT_VERSION
    algorithm: str
    env: str
    seed: int
    budget: int | None = Field(default=None, description="environment steps asked for")
    steps: int | None = Field(default=None, description="environment steps taken (evaluations included where charged)")
    train_seconds: float | None = None
    steps_per_second: float | None = None
    metrics: dict[str, Number] = Field(default_factory=dict)
    ref_point: list[float] | None = None
    num_eval_weights: int | None = None
    points: list[ResultPoint]
    curve: list[dict[str, Number]] = Field(default_factory=list, description="indicators along training")
    hyperparameters: dict[str, Any] = Field(default_factory=dict)
    command: str | None = None
    versions: dict[str, str] = Field(default_factory=dict)
    created: str | None = None

    @property
    def label(self) -> str:
        """The algorithm's display name and the seed."""
        return f"{ALGORITHM_LABELS.get(self.algorithm, self.algorithm)} (seed {self.seed})"


def result_path(folder: Path, algorithm: str, env_id: str, seed: int) -> Path:
    """Where the result of `algorithm` on `env_id` with `seed` lives under `folder`."""
    return folder / env_id / f"{algorithm}-seed{seed}.json"


def write_result(path: Path, result: ResultFile) -> Path:
    """Write `result` to `path` atomically (a temporary sibling, then a rename); NaN is refused.
    Fields never set (a point's weight where it has a command) are left out; the version never is."""
    path.parent.mkdir(parents=True, exist_ok=True)
    staging = path.with_suffix(".json.tmp")
    data = {"format_version": result.format_version, **result.model_dump(exclude_unset=True)}
    staging.write_text(json.dumps(data, indent=1, allow_nan=False))
    os.replace(staging, path)
    return path


def read_result(path: Path) -> ResultFile:
    """Read and validate one result file; ResultError names the file and the first wrong field."""
    try:
        if path.stat().st_size > MAX_RESULT_BYTES:
            raise ResultError(f"{path}: larger than {MAX_RESULT_BYTES} bytes")
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ResultError(f"{path}: not a readable JSON file ({exc})") from None
    try:
        return ResultFile.model_validate(data)
    except ValidationError as exc:
        error = exc.errors()[0]
        field = ".".join(str(part) for part in error["loc"]) or "file"
        raise ResultError(f"{path}: field {field!r}: {error['msg']}") from None


def read_results(folder: Path) -> Iterator[tuple[Path, ResultFile]]:
    """Every readable result under `folder` (`*/*.json`, sorted); unreadable ones are logged and skipped."""
    for path in sorted(folder.glob("*/*.json")):
        try:
            yield path, read_result(path)
        except ResultError as exc:
            logger.warning("skipping result %s", exc)
