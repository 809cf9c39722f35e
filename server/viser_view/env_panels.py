"""Environment scenes drawn beside the objective space: where the agent went, not just what it got.

A panel is data (polylines, labels, and a function from a rollout's observations to panel
coordinates in roughly a unit cube); the viser wiring draws it in its own frame. Only
environments whose observations have a known spatial meaning get a panel:

- ccdst-v0: the seabed polyline and the submarine's path (observation = (x, depth));
- the lunar landers: the lander's (x, height) over time (observation[0:2], normalised), with the
  landing pad, time as the third axis;
- the continuous mountain cars: the car on the hill (observation[0] = position) over time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

CCDST_IDS = ("ccdst-v0",)
LUNAR_LANDER_IDS = ("mo-lunar-lander-continuous-deterministic-v0", "mo-lunar-lander-continuous-v3")
MOUNTAIN_CAR_IDS = ("mo-mountaincarcontinuous-deterministic-v0", "mo-mountaincarcontinuous-v0")

_CCDST_SCALE = 1.0 / 5.0  # the seabed spans x in [0, 4.6] and depth in [1, 3.86]
_LANDER_X_RANGE = (-1.0, 1.0)  # observation[0]: 0 is the pad's centre, +-1 the screen's edges
_LANDER_HEIGHT = 1.5  # observation[1]: 0 is the pad's height, the lander starts near 1.4
#: The pad spans chunks 4 to 6 of the 11 terrain chunks of a 20-unit-wide world, centred at 10.
_LANDER_PAD = (-0.2, 0.2)
_CAR_POSITION_RANGE = (-1.2, 0.6)
_CAR_GOAL = 0.45
GROUND_COLOUR = (120, 90, 40)
GUIDE_COLOUR = (150, 150, 150)


@dataclass(frozen=True)
class Polyline:
    """A fixed part of the scene: a named polyline of (n, 3) panel coordinates."""

    name: str
    points: np.ndarray
    colour: tuple[int, int, int]


@dataclass(frozen=True)
class PanelLabel:
    """A text label at a panel position."""

    name: str
    text: str
    position: tuple[float, float, float]


@dataclass(frozen=True)
class EnvPanel:
    """An environment scene: fixed polylines and labels, and how to draw a rollout in it."""

    title: str
    lines: tuple[Polyline, ...]
    labels: tuple[PanelLabel, ...]
    trajectory: Callable[[np.ndarray], np.ndarray]
    """Maps a rollout's observations, (T + 1, obs_dim), to (T + 1, 3) panel coordinates."""


def panel_for(env_id: str, typical_length: float) -> EnvPanel | None:
    """The panel of `env_id`, or None where observations have no spatial meaning we know.

    `typical_length` (steps) scales the time axis, so that front-length episodes span it whether
    they last 60 steps or 900.
    """
    time_steps = max(float(typical_length) * 1.2, 10.0)
    if env_id in CCDST_IDS:
        return ccdst_panel()
    if env_id in LUNAR_LANDER_IDS:
        return lunar_lander_panel(time_steps)
    if env_id in MOUNTAIN_CAR_IDS:
        return mountain_car_panel(time_steps)
    return None


def _xyz(point: np.ndarray) -> tuple[float, float, float]:
    x, y, z = (float(c) for c in point)
    return (x, y, z)


def _ccdst_point(x: np.ndarray, depth: np.ndarray) -> np.ndarray:
    # x to the right, depth downwards from the surface at z = 1, in the panel's middle plane.
    x, depth = np.asarray(x, dtype=np.float64), np.asarray(depth, dtype=np.float64)
    return np.stack([x * _CCDST_SCALE, np.full_like(x, 0.5), 1.0 - depth * _CCDST_SCALE], axis=-1)


def ccdst_panel() -> EnvPanel:
    """The seabed (with each vertex's treasure), the sea surface and the submarine's path."""
    from agent.envs.ccdst import SEABED, treasure_value

    seabed = _ccdst_point(SEABED[:, 0], SEABED[:, 1])
    surface = _ccdst_point(np.array([0.0, SEABED[-1, 0]]), np.zeros(2))
    labels = [
        PanelLabel(
            f"treasure_{k}",
            f"{treasure_value(float(np.hypot(*vertex))):.2f}",
            _xyz(seabed[k] + (0.0, 0.0, -0.03)),
        )
        for k, vertex in enumerate(SEABED)
    ]
    labels.append(PanelLabel("title", "CCDST: the seabed and the submarine's path", (0.0, 0.5, 1.15)))
    labels.append(PanelLabel("surface", "surface", _xyz(surface[-1] + (0.0, 0.0, 0.03))))
    return EnvPanel(
        title="ccdst",
        lines=(Polyline("seabed", seabed, GROUND_COLOUR), Polyline("surface", surface, GUIDE_COLOUR)),
        labels=tuple(labels),
        trajectory=lambda observations: _ccdst_point(observations[:, 0], observations[:, 1]),
    )


def _over_time(x: np.ndarray, height: np.ndarray, steps: np.ndarray, time_steps: float) -> np.ndarray:
    return np.stack([x, steps / time_steps, height], axis=-1)


def lunar_lander_panel(time_steps: float) -> EnvPanel:
    """The lander's (x, height) with time along y, over the landing pad's strip."""
    low, high = _LANDER_X_RANGE

    def to_x(x: np.ndarray | float) -> np.ndarray:
        return (np.asarray(x, dtype=np.float64) - low) / (high - low)

    pad_left, pad_right = (float(v) for v in to_x(np.array(_LANDER_PAD)))
    pad = np.array([(pad_left, 0, 0), (pad_right, 0, 0), (pad_right, 1, 0), (pad_left, 1, 0), (pad_left, 0, 0)])
    ground = np.array([(0.0, 0.0, 0.0), (1.0, 0.0, 0.0)])
    time_axis = np.array([(0.0, 0.0, 0.0), (0.0, 1.0, 0.0)])

    def trajectory(observations: np.ndarray) -> np.ndarray:
        steps = np.arange(len(observations), dtype=np.float64)
        return _over_time(to_x(observations[:, 0]), observations[:, 1] / _LANDER_HEIGHT, steps, time_steps)

    return EnvPanel(
        title="lunar lander",
        lines=(
            Polyline("pad", pad, GROUND_COLOUR),
            Polyline("ground", ground, GUIDE_COLOUR),
            Polyline("time_axis", time_axis, GUIDE_COLOUR),
        ),
        labels=(
            PanelLabel("title", "lunar lander: x and height over time", (0.0, 0.0, 1.12)),
            PanelLabel("pad", "landing pad", (pad_left, 0.0, -0.03)),
            PanelLabel("time", f"time → ({time_steps:.0f} steps)", (0.0, 1.02, 0.0)),
        ),
        trajectory=trajectory,
    )


def _hill_height(position: np.ndarray) -> np.ndarray:
    # Gymnasium's Continuous_MountainCarEnv._height, already within [0.1, 1].
    return np.sin(3.0 * np.asarray(position, dtype=np.float64)) * 0.45 + 0.55


def mountain_car_panel(time_steps: float) -> EnvPanel:
    """The car's place on the hill over time, with the hill's profile and the goal."""
    low, high = _CAR_POSITION_RANGE

    def to_x(position: np.ndarray | float) -> np.ndarray:
        return (np.asarray(position, dtype=np.float64) - low) / (high - low)

    profile_positions = np.linspace(low, high, 60)
    hill = np.stack([to_x(profile_positions), np.zeros(60), _hill_height(profile_positions)], axis=-1)
    goal_x = float(to_x(_CAR_GOAL))
    goal_height = float(_hill_height(np.array(_CAR_GOAL)))
    goal = np.array([(goal_x, 0.0, goal_height), (goal_x, 0.0, goal_height + 0.15)])  # a flag post

    def trajectory(observations: np.ndarray) -> np.ndarray:
        steps = np.arange(len(observations), dtype=np.float64)
        positions = observations[:, 0]
        return _over_time(to_x(positions), _hill_height(positions), steps, time_steps)

    return EnvPanel(
        title="mountain car",
        lines=(Polyline("hill", hill, GROUND_COLOUR), Polyline("goal", goal, GUIDE_COLOUR)),
        labels=(
            PanelLabel("title", "mountain car: the car on the hill over time", (0.0, 0.0, 1.12)),
            PanelLabel("goal", "goal", (goal_x, 0.0, goal_height + 0.18)),
            PanelLabel("time", f"time → ({time_steps:.0f} steps)", (0.0, 1.02, 0.0)),
        ),
        trajectory=trajectory,
    )


def is_finite_path(points: np.ndarray) -> bool:
    """Whether a trajectory can be drawn (a diverging env could produce NaN or infinities)."""
    return bool(points.size) and bool(np.all(np.isfinite(points)))
