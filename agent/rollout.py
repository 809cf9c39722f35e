"""One rollout generator: evaluation, `pcn eval`, the server and the viser view all use it.

`rollout` runs the greedy policy conditioned on a command in one environment and yields one
`StepRecord` per environment step, so a caller can stream, stop early (close the generator) or
just sum the rewards.
"""

from __future__ import annotations

from collections.abc import Generator
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from agent.command import Command
from agent.commands import advance_command
from agent.model import ActingPolicy


@dataclass
class StepRecord:
    """What happened at step `t` (0-based) of a conditioned rollout."""

    t: int
    observation: np.ndarray
    """The observation the action was chosen from."""
    action: np.ndarray
    reward: np.ndarray
    accrued_return: np.ndarray
    """Sum of rewards up to and including this step."""
    desired_return: np.ndarray
    """The remaining command after this step (what is still asked for)."""
    desired_horizon: float
    terminated: bool
    truncated: bool
    frame: np.ndarray | None = None
    """The env's rgb_array render after this step, when frames were asked for."""

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated


def validate_command(desired_return: np.ndarray, desired_horizon: float, reward_dim: int) -> Command:
    """The command as a checked `Command` (float32); ValueError with a message a person can act on
    if it is malformed. `Command.validated` is the one place commands are checked."""
    return Command.validated(desired_return, desired_horizon, reward_dim)


def rollout(
    policy: ActingPolicy,
    env: gym.Env,
    desired_return: np.ndarray,
    desired_horizon: float,
    seed: int | None = None,
    render: bool = False,
    max_steps: int | None = None,
) -> Generator[StepRecord, None, None]:
    """Roll out `policy` on `env` for the command, yielding a record per step until the episode ends.

    The command is checked here, when called (ValueError), not at the first step. `env` must have
    been made with render_mode="rgb_array" if `render` is true. The command counts down as rewards
    arrive (clipped to the policy's max_return), exactly as during training.
    """
    command = validate_command(desired_return, desired_horizon, policy.reward_dim)
    return rollout_command(policy, env, command, seed=seed, render=render, max_steps=max_steps)


def rollout_command(
    policy: ActingPolicy,
    env: gym.Env,
    command: Command,
    seed: int | None = None,
    render: bool = False,
    max_steps: int | None = None,
) -> Generator[StepRecord, None, None]:
    """`rollout` for an already validated `Command` (the server validates against its own limits
    first). Closing the generator early ends the episode; the caller closes `env`."""
    if command.desired_return.shape != (policy.reward_dim,):
        raise ValueError(f"desired_return needs {policy.reward_dim} values, got {command.desired_return.size}")
    command_return = command.desired_return.copy()
    command_horizon = np.array(command.desired_horizon, dtype=np.float32)
    observation, _ = env.reset(seed=seed)
    accrued = np.zeros(policy.reward_dim, dtype=np.float64)
    t = 0
    while True:
        obs = np.asarray(observation, dtype=np.float32)
        action = policy.act(obs[None], command_return[None], command_horizon.reshape(1))[0]
        env_action = action if policy.continuous else int(action)
        observation, reward, terminated, truncated, _ = env.step(env_action)
        reward = np.asarray(reward, dtype=np.float32)
        accrued += reward
        command_return, command_horizon = advance_command(command_return, command_horizon, reward, policy.max_return)
        truncated = truncated or (max_steps is not None and t + 1 >= max_steps and not terminated)
        frame = env.render() if render else None
        yield StepRecord(
            t=t,
            observation=obs,
            action=np.atleast_1d(np.asarray(action)),
            reward=reward,
            accrued_return=accrued.copy(),
            desired_return=command_return.copy(),
            desired_horizon=float(command_horizon),
            terminated=bool(terminated),
            truncated=bool(truncated),
            frame=None if frame is None else np.asarray(frame),
        )
        t += 1
        if terminated or truncated:
            return
