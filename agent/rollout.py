"""One rollout generator: evaluation, `pcn eval`, the server and the viser view all use it.

`rollout` runs the greedy policy conditioned on a command in one environment and yields one
`StepRecord` per environment step, so a caller can stream, stop early (close the generator) or
just sum the rewards. `rollout_batch` runs many commands in lock-step, one environment each and
one policy call per step for all still-running episodes; each of its episodes is step for step
the episode `rollout_command` gives the same command (both step through `_Episode`, and both call
the policy through `act_rows`).
"""

from __future__ import annotations

import threading
from collections.abc import Generator, Sequence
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
    episode = _Episode(policy, env, command, seed, max_steps)
    while True:
        action = act_rows(
            policy, episode.observation[None], episode.command_return[None], episode.command_horizon.reshape(1)
        )[0]
        record = episode.step(action, render)
        yield record
        if record.done:
            return


ROW_BLOCK = 16
"""The policy is always called on a multiple of this many rows (`act_rows` pads). BLAS picks its
summation order by the number of rows (a matrix-vector product for one, small-matrix kernels for a
few), so the same observation and command got actions a last bit apart alone and in a batch, and
a command's episode would depend on how many others ran beside it. Padded to multiples of 16 a
row's action is the same bits in any batch (MKL here; tests/agent/test_rollout_batch.py checks
it), so the single and the batched rollout of a command are the same episode."""


def act_rows(
    policy: ActingPolicy, observations: np.ndarray, desired_returns: np.ndarray, desired_horizons: np.ndarray
) -> np.ndarray:
    """`policy.act` on the rows, padded (with copies of the last row) to a multiple of `ROW_BLOCK`."""
    rows = observations.shape[0]
    padding = -rows % ROW_BLOCK
    if padding:
        observations, desired_returns, desired_horizons = (
            np.concatenate([values, np.repeat(values[-1:], padding, axis=0)])
            for values in (observations, desired_returns, desired_horizons)
        )
    return np.asarray(policy.act(observations, desired_returns, desired_horizons))[:rows]


class _Episode:
    """One episode's state between policy calls: the observation, the command counting down (as
    during training), the accrued return and the step count. Both generators step through it."""

    def __init__(
        self, policy: ActingPolicy, env: gym.Env, command: Command, seed: int | None, max_steps: int | None
    ) -> None:
        self.policy, self.env, self.max_steps = policy, env, max_steps
        self.command_return = command.desired_return.copy()
        self.command_horizon = np.array(command.desired_horizon, dtype=np.float32)
        observation, _ = env.reset(seed=seed)
        self.observation = np.asarray(observation, dtype=np.float32)
        self.accrued = np.zeros(policy.reward_dim, dtype=np.float64)
        self.t = 0

    def step(self, action: np.ndarray, render: bool = False) -> StepRecord:
        """Take `action`, count the command down and return the step's record."""
        policy = self.policy
        env_action = action if policy.continuous else int(action)
        observation, reward, terminated, truncated, _ = self.env.step(env_action)
        reward = np.asarray(reward, dtype=np.float32)
        self.accrued += reward
        self.command_return, self.command_horizon = advance_command(
            self.command_return, self.command_horizon, reward, policy.max_return
        )
        truncated = truncated or (self.max_steps is not None and self.t + 1 >= self.max_steps and not terminated)
        frame = self.env.render() if render else None
        record = StepRecord(
            t=self.t,
            observation=self.observation,
            action=np.atleast_1d(np.asarray(action)),
            reward=reward,
            accrued_return=self.accrued.copy(),
            desired_return=self.command_return.copy(),
            desired_horizon=float(self.command_horizon),
            terminated=bool(terminated),
            truncated=bool(truncated),
            frame=None if frame is None else np.asarray(frame),
        )
        self.observation = np.asarray(observation, dtype=np.float32)
        self.t += 1
        return record


def rollout_batch(
    policy: ActingPolicy,
    envs: Sequence[gym.Env],
    commands: Sequence[Command],
    seeds: Sequence[int | None],
    max_steps: int | None = None,
    stop: threading.Event | None = None,
) -> Generator[list[tuple[int, StepRecord]], None, None]:
    """Roll out `commands[i]` on `envs[i]` from `seeds[i]`, all in lock-step: one policy call per
    step for the episodes still running. Yields, per lock-step, `(i, record)` for each episode that
    took a step (finished ones drop out); episode i's records are exactly what
    `rollout_command(policy, envs[i], commands[i], seeds[i], max_steps=max_steps)` yields. Closing
    the generator ends every episode; the caller closes the environments. Setting `stop` (from
    another thread) ends them before the next reset or lock-step: resetting hundreds of environments
    takes seconds, so a caller that stops does not wait for them all to start."""
    if not len(envs) == len(commands) == len(seeds):
        raise ValueError(f"{len(envs)} environments, {len(commands)} commands and {len(seeds)} seeds")
    for command in commands:
        if command.desired_return.shape != (policy.reward_dim,):
            raise ValueError(f"desired_return needs {policy.reward_dim} values, got {command.desired_return.size}")
    running = {}
    for i, (env, command, seed) in enumerate(zip(envs, commands, seeds, strict=True)):
        if stop is not None and stop.is_set():
            return
        running[i] = _Episode(policy, env, command, seed, max_steps)
    while running:
        if stop is not None and stop.is_set():
            return
        episodes = list(running.items())
        actions = act_rows(
            policy,
            np.stack([episode.observation for _, episode in episodes]),
            np.stack([episode.command_return for _, episode in episodes]),
            np.stack([episode.command_horizon for _, episode in episodes]),
        )
        records = [(i, episode.step(action)) for (i, episode), action in zip(episodes, actions, strict=True)]
        for i, record in records:
            if record.done:
                del running[i]
        yield records
