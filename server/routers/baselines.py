"""Baseline fronts: the result files `pcn compare` writes, for the dashboard's compare view.

Each `<baselines_dir>/<env>/<algorithm>-seed<k>.json` is one front, in the schema of
agent/results.py (which `pcn compare` writes with). Files are read on every request (they are small
and few, and a comparison finishing while the server runs should appear); a file that does not fit
the schema is skipped with a warning instead of failing the request.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Query
from pydantic import BaseModel, ConfigDict, Field

from agent.objectives import objective_names
from agent.results import ResultFile, read_results
from server.deps import SettingsDep
from server.jsonsafe import JsonFloat, finite_or_none

router = APIRouter(prefix="/api/baselines", tags=["baselines"])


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


def _front(path: Path, root: Path, result: ResultFile) -> BaselineFront:
    points = [[finite_or_none(x) for x in p.achieved_return] for p in result.points]
    return BaselineFront(
        id=path.relative_to(root).with_suffix("").as_posix(),
        label=result.label,
        env_id=result.env,
        algorithm=result.algorithm,
        seed=result.seed,
        objective_names=objective_names(result.env, len(points[0]) if points else 0),
        source=result.command or path.name,
        metrics=dict(result.metrics),
        points=points,
    )


@router.get("", summary="Baseline fronts saved by `pcn compare`")
def list_baselines(
    settings: SettingsDep,
    env_id: Annotated[str | None, Query(max_length=200, description="only this environment")] = None,
) -> list[BaselineFront]:
    root = settings.baselines_dir
    if root is None or not root.is_dir():
        return []
    fronts = [_front(path, root, result) for path, result in read_results(root)]
    return [f for f in fronts if env_id is None or f.env_id == env_id]
