"""The 3-D objective space: which dimensions are the axes, and how values map into a unit cube.

Objectives of one front can differ by orders of magnitude (lunar lander: landing in [-100, 100],
fuel in [-30, 0]); drawn raw, the small ones would flatten into a plane. Every dimension is
therefore rescaled linearly so the range it spans on the checkpoint's front, including 0 (every
rollout path starts at the origin), becomes [0, 1]. The range is fixed per checkpoint, so points and
paths stay put while rollouts are added. Pure numpy: no viser, no torch.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: The extra dimension after the objectives: steps taken (for a path), episode length (for a front
#: point) or desired horizon (for a command). It makes a 2-objective front three-dimensional.
HORIZON = "horizon (steps)"
#: The colour-dropdown option that colours every front point alike.
NO_COLOUR = "(none)"

#: Front points when they are not coloured by a dimension: neutral, so rollouts stand out.
PLAIN_POINT_COLOUR = (110, 110, 120)
#: Viridis at five stops: perceptually ordered and readable by colour-blind people.
_VIRIDIS = np.array([(68, 1, 84), (59, 82, 139), (33, 145, 140), (94, 201, 98), (253, 231, 37)], dtype=np.float64)
#: One colour per rollout (tab10 without its grey, which the plain front points use).
ROLLOUT_PALETTE: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (188, 189, 34),
    (23, 190, 207),
)


def dimension_names(objective_names: Sequence[str]) -> tuple[str, ...]:
    """The selectable dimensions: the objectives, then the horizon."""
    return (*objective_names, HORIZON)


@dataclass(frozen=True)
class ObjectiveSpace:
    """Per-dimension ranges mapping objective values (and the horizon) into [0, 1]."""

    names: tuple[str, ...]
    low: np.ndarray
    high: np.ndarray

    @classmethod
    def from_values(cls, names: Sequence[str], values: np.ndarray) -> ObjectiveSpace:
        """The range of `values` (rows of len(names) numbers) and of 0, widened where it is empty.

        An objective that is constant on the front (say, no fuel ever used) would otherwise divide
        by zero; it gets a unit-wide range around its value instead.
        """
        values = np.asarray(values, dtype=np.float64).reshape(-1, len(names))
        with_origin = np.vstack([values, np.zeros((1, len(names)))])
        low, high = with_origin.min(axis=0), with_origin.max(axis=0)
        flat = (high - low) < 1e-9
        low = np.where(flat, low - 0.5, low)
        high = np.where(flat, high + 0.5, high)
        return cls(tuple(names), low, high)

    def index(self, name: str) -> int:
        """The column of dimension `name`; ValueError names the dimensions that exist."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"unknown dimension {name!r}; choose from {list(self.names)}") from None

    def normalise(self, values: np.ndarray) -> np.ndarray:
        """Map rows of dimension values into the unit cube (values off the front may leave it)."""
        values = np.asarray(values, dtype=np.float64)
        return (values - self.low) / (self.high - self.low)


@dataclass(frozen=True)
class AxisChoice:
    """Which dimension is drawn along x, y and z, and which one colours the front points."""

    x: str
    y: str
    z: str
    colour: str = NO_COLOUR

    @property
    def axes(self) -> tuple[str, str, str]:
        return (self.x, self.y, self.z)

    @classmethod
    def default(cls, names: Sequence[str]) -> AxisChoice:
        """The first three dimensions on the axes, the fourth as colour when there is one.

        With two objectives the horizon is the third dimension, hence the z axis; with four or
        more, the fourth objective colours the points.
        """
        names = list(names)
        padded = names + [names[-1]] * max(0, 3 - len(names))
        objectives = len(names) - 1  # the names end with the horizon
        colour = names[3] if objectives >= 4 else NO_COLOUR
        return cls(padded[0], padded[1], padded[2], colour)


def project(space: ObjectiveSpace, axes: AxisChoice, values: np.ndarray) -> np.ndarray:
    """Rows of dimension values as (n, 3) scene coordinates in the unit cube."""
    columns = [space.index(name) for name in axes.axes]
    return space.normalise(np.atleast_2d(values))[:, columns]


def viridis(fractions: np.ndarray) -> np.ndarray:
    """(n, 3) uint8 colours for fractions in [0, 1] (clipped)."""
    fractions = np.clip(np.asarray(fractions, dtype=np.float64), 0.0, 1.0)
    stops = np.linspace(0.0, 1.0, len(_VIRIDIS))
    channels = [np.interp(fractions, stops, _VIRIDIS[:, c]) for c in range(3)]
    return np.stack(channels, axis=-1).round().astype(np.uint8)


def point_colours(space: ObjectiveSpace, axes: AxisChoice, values: np.ndarray) -> np.ndarray:
    """(n, 3) uint8 colours of the front points: viridis over the colour dimension, else plain."""
    values = np.atleast_2d(values)
    if axes.colour == NO_COLOUR:
        return np.tile(np.array(PLAIN_POINT_COLOUR, dtype=np.uint8), (len(values), 1))
    column = space.index(axes.colour)
    return viridis(space.normalise(values)[:, column])


def rollout_colour(number: int) -> tuple[int, int, int]:
    """The colour of the `number`-th rollout (cycling through the palette)."""
    return ROLLOUT_PALETTE[number % len(ROLLOUT_PALETTE)]


def format_value(value: float) -> str:
    """A tick label: short, but exact for the small integers of step counts and CCDST returns."""
    return f"{value:.3g}" if abs(value) < 1e4 else f"{value:.2e}"
