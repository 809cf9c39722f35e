"""Kept evaluations of training runs (time travel): each is a checkpoint with id `<run id>@<step>`.

The listing reads each kept evaluation's checkpoint.json and front.json (validated, no weights);
its weights are verified when it is loaded, by any route that takes a checkpoint id.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends

from server.deps import ServicesDep
from server.errors import error_responses
from server.kept_evaluations import ExplorerRegistry, KeptEvaluation
from server.routers.checkpoints import summarize
from server.routers.runs import RunId
from server.run_views import find_run
from server.schemas import KeptEvaluationSummary, RunEvaluations
from server.services import Services

router = APIRouter(tags=["evaluations"])


def get_explorer_registry(services: ServicesDep) -> ExplorerRegistry:
    registry = services.registry
    if not isinstance(registry, ExplorerRegistry):  # an app built with a plain registry keeps none
        return ExplorerRegistry.for_store(registry.root, services.settings.store_path)
    return registry


ExplorerRegistryDep = Annotated[ExplorerRegistry, Depends(get_explorer_registry)]


def _summary(kept: KeptEvaluation) -> KeptEvaluationSummary:
    return KeptEvaluationSummary(**summarize(kept.entry).model_dump(), run_id=kept.run_id, step=kept.step)


def _limit(services: Services, run_id: str) -> int | None:
    record = services.store.get_run(run_id)
    value = None if record is None else record.config.get("keep_evaluations")
    return value if isinstance(value, int) else None


@router.get(
    "/api/runs/{run_id}/evaluations",
    summary="A run's kept evaluations",
    responses=error_responses(404, 422, 503),
)
def run_evaluations(run_id: RunId, services: ServicesDep, registry: ExplorerRegistryDep) -> RunEvaluations:
    """The evaluations whose networks the run kept, oldest first: each can be rolled out, exported
    or opened in Explore by its id `<run id>@<step>`. A live run's list grows as it evaluates."""
    find_run(services, run_id)
    kept = registry.evaluations(run_id)
    return RunEvaluations(
        run_id=run_id, keep_evaluations=_limit(services, run_id), evaluations=[_summary(k) for k in kept]
    )


@router.get("/api/evaluations", summary="Every run's kept evaluations", responses=error_responses(503))
def all_evaluations(services: ServicesDep, registry: ExplorerRegistryDep) -> list[KeptEvaluationSummary]:
    """The kept evaluations of every run in the store, newest run first, each run's oldest first."""
    return [_summary(k) for run in services.store.list_runs() for k in registry.evaluations(run.id)]
