"""A command (desired return, desired horizon) checked against a checkpoint and the server's limits."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.checkpoint import Checkpoint
from agent.rollout import validate_command as validate_for_policy


@dataclass(frozen=True)
class Command:
    """A validated command for one checkpoint."""

    desired_return: np.ndarray
    desired_horizon: int


def validate_command(
    checkpoint: Checkpoint, desired_return: list[float], desired_horizon: int, max_horizon: int
) -> Command:
    """Check a command against the checkpoint and the server's limits; ValueError says what is wrong."""
    meta = checkpoint.meta
    reward_dim = meta.spaces.reward_dim
    if len(desired_return) != reward_dim:
        names = ", ".join(meta.spaces.objective_names)
        raise ValueError(
            f"desired_return needs {reward_dim} values ({names}) for {meta.env.id}, got {len(desired_return)}"
        )
    if desired_horizon > max_horizon:
        raise ValueError(f"desired_horizon {desired_horizon} is above this server's maximum of {max_horizon}")
    command = Command(np.asarray(desired_return, dtype=np.float64), int(desired_horizon))
    validate_for_policy(command.desired_return, command.desired_horizon, reward_dim)
    return command
