"""A command for a conditioned policy: validated once, held as the float32 the network reads.

A command is a desired return (one value per objective) and a desired horizon (whole steps).
Every way into a rollout (evaluation, `pcn eval`, the server's websocket and REST endpoint, the
viser view) builds a `Command` through `Command.validated`, which checks it and converts it to
float32 once; `agent.rollout.rollout` only ever sees a `Command`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from agent.checkpoint import Checkpoint

MAX_COMMAND_VALUE = 1e9
"""Largest magnitude of a desired-return entry: far beyond any return here, and still exact
enough (and finite) in float32."""


@dataclass(frozen=True)
class Command:
    """A checked command: `desired_return` is a read-only float32 vector, `desired_horizon` >= 1."""

    desired_return: np.ndarray
    desired_horizon: int

    @classmethod
    def validated(
        cls,
        desired_return: Sequence[float] | np.ndarray,
        desired_horizon: float,
        reward_dim: int,
        *,
        max_horizon: int | None = None,
        objective_names: Sequence[str] = (),
        env_id: str | None = None,
    ) -> Command:
        """Check a command for a policy with `reward_dim` objectives (and, given, a largest horizon);
        ValueError with a message a person can act on if it is malformed."""
        values = np.asarray(desired_return, dtype=np.float64)
        if values.shape != (reward_dim,):
            names = f" ({', '.join(objective_names)})" if objective_names else ""
            where = f" for {env_id}" if env_id else ""
            raise ValueError(f"desired_return needs {reward_dim} values{names}{where}, got {values.size}")
        if not np.all(np.isfinite(values)):
            raise ValueError("desired_return must be finite numbers (no NaN or infinity)")
        if np.any(np.abs(values) > MAX_COMMAND_VALUE):
            raise ValueError(f"desired_return values must lie between -{MAX_COMMAND_VALUE:g} and {MAX_COMMAND_VALUE:g}")
        if isinstance(desired_horizon, bool) or not _is_whole(desired_horizon) or desired_horizon < 1:
            raise ValueError(f"desired_horizon must be a positive integer, got {desired_horizon}")
        if max_horizon is not None and desired_horizon > max_horizon:
            raise ValueError(f"desired_horizon {desired_horizon} is above this server's maximum of {max_horizon}")
        command_return = values.astype(np.float32)
        command_return.flags.writeable = False
        return cls(command_return, int(desired_horizon))

    @classmethod
    def for_checkpoint(
        cls,
        checkpoint: Checkpoint,
        desired_return: Sequence[float] | np.ndarray,
        desired_horizon: float,
        max_horizon: int | None = None,
    ) -> Command:
        """`validated` against a checkpoint's objectives (named in the error) and an optional limit."""
        meta = checkpoint.meta
        return cls.validated(
            desired_return,
            desired_horizon,
            meta.spaces.reward_dim,
            max_horizon=max_horizon,
            objective_names=meta.spaces.objective_names,
            env_id=meta.env.id,
        )


def _is_whole(value: float) -> bool:
    try:
        number = float(value)
    except (TypeError, ValueError):
        return False
    return bool(np.isfinite(number)) and number == int(number)
