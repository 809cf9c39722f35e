"""Reliability: one command run N times over seeds, and how often stated conditions held.

The runs go through `agent.reliability.assess_command` (the seeds' episodes in lock-step, each the
evaluator's `run_episode` for its seed) in a rollout slot of the server's pool, off the event loop
and bounded like every rollout;
a request asks for at most `limits.max_reliability_runs` runs, so one request holds its slot for a
bounded time. The page asks in chunks (seeds seed, seed + 10, ...) to show progress.
"""

from __future__ import annotations

import logging

import anyio
from fastapi import APIRouter, HTTPException

from agent.checkpoint import Checkpoint
from agent.command import Command
from agent.reliability import DETERMINISTIC_ENV_IDS, Condition, Reliability, Run, assess_command, preset_conditions
from server.deps import Authorized, RegistryDep, RunnerDep, SettingsDep
from server.errors import error_responses
from server.jsonsafe import finite_list
from server.protocol import (
    MAX_RELIABILITY_RUNS,
    ConditionCount,
    ReliabilityCondition,
    ReliabilityInfo,
    ReliabilityRequest,
    ReliabilityResult,
    ReliabilityRun,
)
from server.routers.checkpoints import CheckpointId

router = APIRouter(tags=["reliability"])
logger = logging.getLogger(__name__)


def _condition(wire: ReliabilityCondition) -> Condition:
    quantity: int | str = "length" if wire.objective is None else wire.objective
    return Condition(quantity, wire.comparison, float(wire.threshold), wire.label)  # type: ignore[arg-type]


def _wire(condition: Condition) -> ReliabilityCondition:
    objective = None if condition.quantity == "length" else int(condition.quantity)
    return ReliabilityCondition(
        objective=objective, comparison=condition.comparison, threshold=condition.threshold, label=condition.label
    )


@router.get(
    "/api/checkpoints/{checkpoint_id}/reliability",
    summary="What a reliability request can ask of a checkpoint",
    responses=error_responses(404, 409, 422),
)
async def reliability_info(checkpoint_id: CheckpointId, registry: RegistryDep) -> ReliabilityInfo:
    """The task's preset conditions (the lander's "lands": landing > 0) and whether its episodes
    depend on the seed at all."""
    meta, _ = await anyio.to_thread.run_sync(registry.front, checkpoint_id)
    return ReliabilityInfo(
        checkpoint=checkpoint_id,
        env_id=meta.env.id,
        deterministic_env=meta.env.id in DETERMINISTIC_ENV_IDS,
        max_runs=MAX_RELIABILITY_RUNS,
        preset_conditions=[_wire(c) for c in preset_conditions(meta.env.id)],
    )


def _assess(
    checkpoint: Checkpoint, command: Command, request: ReliabilityRequest, conditions: list[Condition], max_steps: int
) -> Reliability:
    return assess_command(
        checkpoint.policy,
        checkpoint.make_env,
        checkpoint.env_id,
        command.desired_return,
        command.desired_horizon,
        request.seed,
        request.runs,
        conditions,
        max_steps=max_steps,
    )


def _run_out(run: Run) -> ReliabilityRun:
    return ReliabilityRun(
        seed=run.seed, achieved_return=finite_list(run.achieved_return), length=run.length, held=run.held
    )


@router.post(
    "/api/checkpoints/{checkpoint_id}/reliability",
    summary="Run one command N times",
    dependencies=[Authorized],
    responses=error_responses(401, 403, 404, 409, 422, 429),
)
async def run_reliability(
    checkpoint_id: CheckpointId,
    request: ReliabilityRequest,
    registry: RegistryDep,
    runner: RunnerDep,
    settings: SettingsDep,
) -> ReliabilityResult:
    """Roll the command out `runs` times, seeds seed, seed + 1, ... (what `pcn eval`'s
    evaluate_command does per seed), and count per condition the runs it held in."""
    if request.runs > MAX_RELIABILITY_RUNS:
        raise HTTPException(
            422, f"runs {request.runs} is above this server's maximum of {MAX_RELIABILITY_RUNS} runs a request"
        )
    checkpoint = await anyio.to_thread.run_sync(registry.load, checkpoint_id)
    try:
        command = Command.for_checkpoint(
            checkpoint, request.desired_return, request.desired_horizon, settings.max_horizon
        )
        conditions = [_condition(c) for c in request.conditions]
        for condition in conditions:
            condition.check(checkpoint.policy.reward_dim)
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from None
    result = await runner.call(_assess, checkpoint, command, request, conditions, runner.max_steps)
    names = checkpoint.meta.spaces.objective_names
    return ReliabilityResult(
        checkpoint=checkpoint_id,
        desired_return=finite_list(request.desired_return),
        desired_horizon=command.desired_horizon,
        runs=[_run_out(run) for run in result.runs],
        conditions=[
            ConditionCount(**wire.model_dump(), description=condition.describe(names), held=held, runs=len(result.runs))
            for wire, condition, held in zip(request.conditions, conditions, result.held_counts, strict=True)
        ],
        identical=result.identical,
        deterministic_env=result.deterministic_env,
    )
