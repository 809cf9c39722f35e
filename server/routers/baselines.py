"""Baseline fronts: the result files `pcn compare` writes, for the dashboard's compare view.

Each `<baselines_dir>/<env>/<algorithm>-seed<k>.json` is one front. Files are read on every
request (they are small and few, and a comparison finishing while the server runs should appear);
a file that does not parse is skipped with a warning instead of failing the request.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Query
from pydantic import BaseModel, ConfigDict, Field

from agent.compare import ALGORITHM_LABELS
from agent.objectives import objective_names
from server.deps import SettingsDep
from server.jsonsafe import JsonFloat

logger = logging.getLogger(__name__)
router = APIRouter(prefix="/api/baselines", tags=["baselines"])

LABELS = ALGORITHM_LABELS
MAX_FILE_BYTES = 4 * 1024 * 1024


class BaselineFront(BaseModel):
    """One algorithm's evaluated front on one environment and seed."""

    model_config = ConfigDict(extra="forbid")

    id: str = Field(description="<env>/<algorithm>-seed<k>")
    label: str
    env_id: str
    algorithm: str
    seed: int
    objective_names: list[str]
    source: str = Field(description="where the front comes from (the command that produced it)")
    metrics: dict[str, JsonFloat]
    points: list[list[JsonFloat]] = Field(description="achieved returns")


def _finite(value: Any) -> float | None:
    return float(value) if isinstance(value, int | float) and math.isfinite(value) else None


def _read(path: Path, root: Path) -> BaselineFront | None:
    try:
        if path.stat().st_size > MAX_FILE_BYTES:
            raise ValueError("file too large")
        data = json.loads(path.read_text(encoding="utf-8"))
        points = [[_finite(x) for x in p["achieved_return"]] for p in data["points"]]
        algorithm, env_id, seed = str(data["algorithm"]), str(data["env"]), int(data["seed"])
        return BaselineFront(
            id=path.relative_to(root).with_suffix("").as_posix(),
            label=f"{LABELS.get(algorithm, algorithm)} (seed {seed})",
            env_id=env_id,
            algorithm=algorithm,
            seed=seed,
            objective_names=objective_names(env_id, len(points[0]) if points else 0),
            source=str(data.get("command", path.name)),
            metrics={str(k): _finite(v) for k, v in dict(data.get("metrics", {})).items()},
            points=points,
        )
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        logger.warning("skipping baseline %s: %s", path, exc)
        return None


@router.get("", summary="Baseline fronts saved by `pcn compare`")
def list_baselines(
    settings: SettingsDep,
    env_id: Annotated[str | None, Query(max_length=200, description="only this environment")] = None,
) -> list[BaselineFront]:
    root = settings.baselines_dir
    if root is None or not root.is_dir():
        return []
    fronts = [front for path in sorted(root.glob("*/*.json")) if (front := _read(path, root)) is not None]
    return [f for f in fronts if env_id is None or f.env_id == env_id]
