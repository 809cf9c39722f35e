"""Checkpoints: the registry's listing and one checkpoint's metadata."""

from __future__ import annotations

from contextlib import suppress
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Path

from agent.checkpoint import CheckpointMeta
from server.deps import RegistryDep
from server.errors import error_responses
from server.jsonsafe import finite_json, finite_list
from server.registry import BrokenCheckpointError, CheckpointEntry, CheckpointNotFoundError
from server.schemas import CheckpointDetail, CheckpointSummary

router = APIRouter(prefix="/api/checkpoints", tags=["checkpoints"])

CheckpointId = Annotated[str, Path(min_length=1, max_length=200, description="registry id (folder name)")]


def _meta_fields(meta: CheckpointMeta) -> dict[str, Any]:
    return {
        "env_id": meta.env.id,
        "objective_names": meta.spaces.objective_names,
        "reward_dim": meta.spaces.reward_dim,
        "action_type": meta.spaces.action.type,
        "steps": meta.steps,
        "seed": meta.seed,
        "created": meta.created,
        "wall_time": meta.wall_time,
        "metrics": meta.metrics,
        "ref_point": meta.ref_point,
        "max_return": meta.max_return,
    }


def summarize(entry: CheckpointEntry) -> CheckpointSummary:
    status: Literal["ok", "broken"] = "ok" if entry.ok else "broken"
    if entry.meta is None:
        return CheckpointSummary(id=entry.id, status=status, error=entry.error)
    return CheckpointSummary(
        id=entry.id, status=status, error=entry.error, front_size=entry.front_size, **_meta_fields(entry.meta)
    )


@router.get("", summary="List checkpoints")
def list_checkpoints(registry: RegistryDep) -> list[CheckpointSummary]:
    """Every checkpoint folder, rescanned on each call; broken folders are listed with their error.

    Each listed checkpoint is loaded (the registry caches loaded ones and re-checks changed
    folders), so weights that do not match checkpoint.json are listed as broken before a client
    picks them, not only once it tries to roll one out."""
    entries = registry.entries()
    for entry in entries:
        if entry.ok:
            with suppress(BrokenCheckpointError, CheckpointNotFoundError):
                registry.load(entry.id)
    return [summarize(registry.entry(entry.id)) for entry in entries]


@router.get("/{checkpoint_id}", summary="One checkpoint's metadata", responses=error_responses(404, 422))
def get_checkpoint(checkpoint_id: CheckpointId, registry: RegistryDep) -> CheckpointDetail:
    """Metadata of one checkpoint. Loads (and so verifies) its weights: `status` is "broken" with
    the reason if they do not match checkpoint.json."""
    error = None
    try:
        registry.load(checkpoint_id)
    except BrokenCheckpointError as exc:
        error = str(exc)
    entry = registry.entry(checkpoint_id)
    if entry.meta is None:
        return CheckpointDetail(id=entry.id, status="broken", error=entry.error or error)
    meta = entry.meta
    return CheckpointDetail(
        id=entry.id,
        status="ok" if error is None else "broken",
        error=error,
        front_size=entry.front_size,
        **_meta_fields(meta),
        env_kwargs=finite_json(meta.env.kwargs),
        spaces=finite_json(meta.spaces.model_dump()),
        model=meta.model.model_dump(),
        scaling_factor=finite_list(meta.scaling_factor),
        config=finite_json(meta.config),
        command=meta.command,
        versions=meta.versions,
    )
