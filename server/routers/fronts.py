"""Fronts: a checkpoint's learned front and the fronts a training run evaluated along the way."""

from __future__ import annotations

from typing import Annotated

import numpy as np
from fastapi import APIRouter, Query

import agent.envs as envs
from agent.buffer import non_dominated_mask
from server.deps import RegistryDep, ServicesDep
from server.errors import error_responses
from server.jsonsafe import finite_json, finite_list
from server.routers.checkpoints import CheckpointId
from server.routers.runs import RunId
from server.run_views import find_run
from server.schemas import CheckpointFront, FrontPointOut, FrontSnapshot, RunFronts

router = APIRouter(tags=["fronts"])


@router.get(
    "/api/checkpoints/{checkpoint_id}/front",
    summary="A checkpoint's learned front",
    responses=error_responses(404, 409, 422),
)
def checkpoint_front(checkpoint_id: CheckpointId, registry: RegistryDep) -> CheckpointFront:
    """Each front point's command and the returns its evaluation rollouts achieved, with the
    environment's true front where it is known (CCDST) for comparison. Points another point
    dominates are kept (they are evaluation results too) and marked `dominated`."""
    meta, front = registry.front(checkpoint_id)
    true_front = envs.known_front(meta.env.id)
    achieved = np.array([point.achieved_return for point in front.points], dtype=np.float64)
    on_front = non_dominated_mask(achieved) if len(front.points) else np.zeros(0, dtype=bool)
    return CheckpointFront(
        checkpoint=checkpoint_id,
        env_id=meta.env.id,
        objective_names=meta.spaces.objective_names,
        ref_point=finite_list(meta.ref_point),
        points=[
            FrontPointOut(**point.model_dump(), dominated=not bool(keep))
            for point, keep in zip(front.points, on_front, strict=True)
        ],
        true_front=None if true_front is None else true_front.tolist(),
    )


@router.get("/api/runs/{run_id}/fronts", summary="Fronts a run evaluated", responses=error_responses(404, 422, 503))
def run_fronts(
    run_id: RunId,
    services: ServicesDep,
    after: Annotated[int, Query(ge=0, le=2**62, description="only fronts with a larger id")] = 0,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> RunFronts:
    find_run(services, run_id)
    rows = services.store.fronts(run_id, after, limit)
    snapshots = [FrontSnapshot(id=row.id, step=row.step, time=row.time, points=finite_json(row.points)) for row in rows]
    return RunFronts(run_id=run_id, fronts=snapshots, next_after=rows[-1].id if rows else after)
