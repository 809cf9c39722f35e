"""The 3-D view's state and logic, free of viser: checkpoints, axes, rollouts and their geometry.

`FrontViewer` is what the viser wiring (`server.viser_view.scene`) draws, and what tests drive
directly. Rollouts go through `agent.rollout.rollout`, the generator `pcn eval` and the server
use, so a path drawn here ends where `pcn eval` says the command ends.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import gymnasium as gym
import numpy as np

from server.viser_view.env_panels import EnvPanel, panel_for
from server.viser_view.space import (
    NO_COLOUR,
    AxisChoice,
    ObjectiveSpace,
    dimension_names,
    project,
    rollout_colour,
)

if TYPE_CHECKING:
    from agent.checkpoint import Checkpoint
    from agent.rollout import StepRecord

logger = logging.getLogger(__name__)

#: Rollouts of environments without a time limit stop here rather than run forever.
MAX_ROLLOUT_STEPS = 10_000


class ViewerError(ValueError):
    """A request the viewer cannot serve (unknown checkpoint, empty folder); the message says why."""


@dataclass(frozen=True)
class Command:
    """What to ask the policy for, and which seed to reset the environment with."""

    desired_return: tuple[float, ...]
    desired_horizon: float
    seed: int
    source: str = "command"
    """Where the command came from, for the legend ("front point 3" or "command")."""


@dataclass(frozen=True)
class RolloutTrace:
    """One rollout as data, so it can be redrawn in whichever axes are chosen later."""

    number: int
    checkpoint_id: str
    command: Command
    accrued: np.ndarray
    """(T + 1, objectives): the accrued return before the first step (zeros) and after each step."""
    observations: np.ndarray
    """(T + 1, obs_dim): the reset observation and the observation after each step."""
    finished: bool
    """False while the rollout is still running (a live update) or when it was stopped."""

    @property
    def length(self) -> int:
        return len(self.accrued) - 1

    @property
    def achieved_return(self) -> np.ndarray:
        return self.accrued[-1]

    @property
    def colour(self) -> tuple[int, int, int]:
        return rollout_colour(self.number)

    def dimension_values(self) -> np.ndarray:
        """(T + 1, objectives + 1): the accrued return and the steps taken, the path's vertices."""
        steps = np.arange(len(self.accrued), dtype=np.float64)[:, None]
        return np.hstack([self.accrued, steps])

    def desired_values(self) -> np.ndarray:
        """The command as a point in the same dimensions: desired return and desired horizon."""
        return np.array([*self.command.desired_return, self.command.desired_horizon], dtype=np.float64)


class ObservationRecorder(gym.Wrapper):
    """Keeps every observation the environment returns while the rollout generator steps it.

    A StepRecord holds the observation its action was chosen from, so the state after the last
    step (where the submarine found the treasure, where the lander came to rest) is in none of
    them; recording what `step` returns keeps it without stepping the environment ourselves.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.observations: list[np.ndarray] = []

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        observation, info = self.env.reset(**kwargs)
        self.observations = [np.array(observation, dtype=np.float64).ravel()]
        return observation, info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, info = self.env.step(action)
        self.observations.append(np.array(observation, dtype=np.float64).ravel())
        return observation, reward, terminated, truncated, info


def informative_axes(names: Sequence[str], front_values: np.ndarray) -> AxisChoice:
    """The default axes, with the colour on a dimension that varies over the front: the lander's
    fourth objective (side-engine fuel) is often the same for every point, which colours nothing."""
    axes = AxisChoice.default(names)
    if axes.colour == NO_COLOUR or not len(front_values):
        return axes
    spread = np.ptp(np.asarray(front_values, dtype=np.float64), axis=0)
    names = list(names)
    if spread[names.index(axes.colour)] > 1e-9:
        return axes
    varying = [name for k, name in enumerate(names) if spread[k] > 1e-9 and name not in axes.axes]
    return AxisChoice(axes.x, axes.y, axes.z, varying[0] if varying else NO_COLOUR)


def _time_limit(env_id: str) -> int | None:
    """The registered episode limit of `env_id`, if it has one and the id is registered."""
    import agent.envs

    try:
        agent.envs.require_registered_env_id(env_id)  # registers mo-gymnasium's ids too
        return gym.spec(env_id).max_episode_steps
    except (ValueError, gym.error.Error):  # not a registered id
        return None


def list_checkpoints(checkpoints_dir: str | Path) -> list[str]:
    """Ids (folder names) of the valid checkpoints in `checkpoints_dir`, sorted.

    Hidden folders are skipped: `save_checkpoint` stages and retires checkpoints in dot-folders
    beside the real ones. A folder whose checkpoint.json does not validate is logged and skipped,
    so one broken checkpoint does not hide the others.
    """
    from agent.checkpoint import META_FILE, CheckpointError, read_meta

    folder = Path(checkpoints_dir)
    if not folder.is_dir():
        raise ViewerError(f"{folder}: no such folder of checkpoints")
    ids = []
    for child in sorted(folder.iterdir()):
        if child.name.startswith(".") or not (child / META_FILE).is_file():
            continue
        try:
            read_meta(child)
        except CheckpointError as exc:
            logger.warning("skipping checkpoint %s: %s", child.name, exc)
            continue
        ids.append(child.name)
    return ids


class FrontViewer:
    """One checkpoint's front in a chosen 3-D projection, and the rollouts run on it."""

    def __init__(self, checkpoints_dir: str | Path, checkpoint_id: str | None = None) -> None:
        self.checkpoints_dir = Path(checkpoints_dir)
        self.checkpoint_ids = list_checkpoints(self.checkpoints_dir)
        if not self.checkpoint_ids:
            raise ViewerError(f"{self.checkpoints_dir}: no checkpoints (train one with `pcn train --out ...`)")
        self.traces: list[RolloutTrace] = []
        self._numbers = 0
        if checkpoint_id is not None:
            self.select(checkpoint_id)
        else:
            self._select_first_loadable()

    # ------------------------------------------------------------------ checkpoints
    def _select_first_loadable(self) -> None:
        from agent.checkpoint import CheckpointError

        for checkpoint_id in self.checkpoint_ids:
            try:
                self.select(checkpoint_id)
                return
            except CheckpointError as exc:
                logger.warning("cannot show checkpoint %s: %s", checkpoint_id, exc)
        raise ViewerError(f"{self.checkpoints_dir}: none of the checkpoints loads; see the warnings above")

    def select(self, checkpoint_id: str) -> None:
        """Load and show `checkpoint_id`; the rollouts of the previous checkpoint are dropped.

        Raises ViewerError for an unknown id and CheckpointError for one that does not load, in
        which case the previous checkpoint stays shown.
        """
        from agent.checkpoint import load_checkpoint

        if checkpoint_id not in self.checkpoint_ids:
            raise ViewerError(
                f"no checkpoint {checkpoint_id!r} in {self.checkpoints_dir}; "
                f"choose from {', '.join(self.checkpoint_ids)}"
            )
        checkpoint = load_checkpoint(self.checkpoints_dir / checkpoint_id)
        self.checkpoint_id = checkpoint_id
        self.checkpoint: Checkpoint = checkpoint
        self.names = dimension_names(checkpoint.meta.spaces.objective_names)
        values = [self.front_values(), *(self._command_values(p) for p in checkpoint.front.points)]
        self.space = ObjectiveSpace.from_values(self.names, np.vstack(values))
        self.axes = informative_axes(self.names, self.front_values())
        lengths = [p.length for p in checkpoint.front.points] or [1.0]
        self.panel: EnvPanel | None = panel_for(checkpoint.env_id, max(lengths))
        self.traces = []
        logger.info(
            "showing checkpoint %s (%s, %d front points)",
            checkpoint_id,
            checkpoint.env_id,
            len(checkpoint.front.points),
        )

    @property
    def reward_dim(self) -> int:
        return self.checkpoint.meta.spaces.reward_dim

    def front_values(self) -> np.ndarray:
        """(N, objectives + 1): each front point's achieved return and episode length."""
        points = self.checkpoint.front.points
        return np.array([[*p.achieved_return, p.length] for p in points], dtype=np.float64).reshape(
            len(points), len(self.names)
        )

    @staticmethod
    def _command_values(point: Any) -> np.ndarray:
        return np.array([*point.desired_return, point.desired_horizon], dtype=np.float64)

    def max_horizon(self) -> int:
        """The horizon slider's end: beyond the front's longest command, within the time limit."""
        points = self.checkpoint.front.points
        longest = max([p.desired_horizon for p in points] + [p.length for p in points] + [1.0])
        limit = _time_limit(self.checkpoint.env_id)
        horizon = int(np.ceil(longest * 1.5))
        return max(int(np.ceil(longest)), min(horizon, limit) if limit else horizon, 2)

    # ------------------------------------------------------------------ geometry
    def set_axes(self, axes: AxisChoice) -> None:
        """Choose the axes and colour; ValueError for a dimension this checkpoint does not have."""
        for name in axes.axes:
            self.space.index(name)  # raises, naming the dimensions that exist
        if axes.colour != NO_COLOUR:
            self.space.index(axes.colour)
        self.axes = axes

    def point_positions(self) -> np.ndarray:
        """(N, 3) scene coordinates of the front points in the current axes."""
        return project(self.space, self.axes, self.front_values())

    def origin_position(self) -> np.ndarray:
        """Where every path starts: zero return after zero steps."""
        return project(self.space, self.axes, np.zeros(len(self.names)))[0]

    def path_positions(self, trace: RolloutTrace) -> np.ndarray:
        """(T + 1, 3): the accrued-return path from the origin to the achieved return."""
        return project(self.space, self.axes, trace.dimension_values())

    def desired_position(self, trace: RolloutTrace) -> np.ndarray:
        """The desired return (at the desired horizon) of the trace's command."""
        return project(self.space, self.axes, trace.desired_values())[0]

    def panel_path(self, trace: RolloutTrace) -> np.ndarray | None:
        """The trace in the environment panel's coordinates, or None without a panel."""
        if self.panel is None or not len(trace.observations):
            return None
        return self.panel.trajectory(np.asarray(trace.observations))

    # ------------------------------------------------------------------ rollouts
    def command_for_point(self, index: int, seed: int) -> Command:
        """The command that produced front point `index`: its desired return and horizon."""
        points = self.checkpoint.front.points
        if not 0 <= index < len(points):
            raise ViewerError(f"front point {index} does not exist; the front has {len(points)} points")
        point = points[index]
        # Numbered from 1, as Explore numbers the same points.
        return Command(tuple(point.desired_return), float(point.desired_horizon), int(seed), f"front point {index + 1}")

    def next_number(self) -> int:
        """A fresh rollout number; it picks the rollout's colour."""
        number = self._numbers
        self._numbers += 1
        return number

    def run(
        self,
        command: Command,
        number: int,
        should_stop: Callable[[], bool] = lambda: False,
        on_progress: Callable[[RolloutTrace], None] | None = None,
        progress_every: float = 0.25,
    ) -> RolloutTrace:
        """Roll the current checkpoint's policy out for `command` with the shared rollout generator.

        Blocks for the whole episode, so callers run it off viser's event loop. `on_progress`
        gets the partial trace every `progress_every` seconds (long lunar lander episodes can be
        watched as they grow); `should_stop` is polled every step. Raises ValueError for a
        malformed command.
        """
        from agent.rollout import rollout

        checkpoint, checkpoint_id = self.checkpoint, self.checkpoint_id
        env = ObservationRecorder(checkpoint.make_env())
        # A generator, though typed as an Iterator: closing it ends a stopped episode at once.
        records = cast(
            "Generator[StepRecord, None, None]",
            rollout(
                checkpoint.policy,
                env,
                np.array(command.desired_return, dtype=np.float64),
                command.desired_horizon,
                seed=command.seed,
                max_steps=MAX_ROLLOUT_STEPS,
            ),
        )
        accrued = [np.zeros(checkpoint.meta.spaces.reward_dim)]
        finished, last_progress = False, time.monotonic()

        def trace(done: bool) -> RolloutTrace:
            observations = np.array(env.observations[: len(accrued)])
            return RolloutTrace(number, checkpoint_id, command, np.array(accrued), observations, done)

        try:
            for record in records:
                accrued.append(np.asarray(record.accrued_return, dtype=np.float64))
                finished = record.done
                if should_stop():
                    break
                if on_progress is not None and time.monotonic() - last_progress >= progress_every:
                    on_progress(trace(False))
                    last_progress = time.monotonic()
        finally:
            records.close()
            env.close()
        return trace(finished)

    def add_trace(self, trace: RolloutTrace) -> None:
        self.traces.append(trace)

    def clear(self) -> None:
        """Forget every rollout (the colours start over)."""
        self.traces = []
        self._numbers = 0
