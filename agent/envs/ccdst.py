"""The continuous convex Deep Sea Treasure (CCDST) of the thesis, section 2.1.1.

A submarine starts at the origin of a plane whose y axis points down (depth). Each step it moves one
unit along a heading chosen by the action; a step whose segment reaches the seabed collects the
treasure where it first touches it, worth ``sqrt(25 - (d - 6)^2) + 1`` for the distance ``d`` of that
point from the origin, and ends the episode. Every step costs -1 on the first objective, and the
episode ends after six steps even if no treasure was found, so the fixed horizon is part of the MDP
(``terminated=True``, never ``truncated``).

Two faults of the published implementation are deliberately not repeated: it returned its mutable
state array as the observation (so every stored observation became the last position) and its
``reset`` took no ``options``.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import EzPickle

#: The seabed polyline, (x, depth) per vertex; vertex k lies at distance about k from the origin.
SEABED = np.array(
    [(0.0, 1.0), (0.35, 1.97), (1.03, 2.82), (2.00, 3.46), (3.21, 3.83), (4.60, 3.86)],
    dtype=np.float64,
)
MAX_STEPS = 6
MAX_TREASURE = 6.0
#: A step that ends this close (in units of its own length) to the seabed counts as touching it, so
#: that the exact optimum, which ends a step precisely on the seabed, survives floating point.
TOUCH_TOLERANCE = 1e-9


def heading_step(action: float) -> np.ndarray:
    """The unit displacement for an action in [0, 1] (clipped): heading ``pi*a/3 + 2*pi/3``.

    The step is ``(sin(theta), -cos(theta))``: ``a = 1`` goes straight down, ``a = 0`` sixty degrees
    off vertical towards +x. The agent therefore always moves down and to the right, never back.
    """
    clipped = min(max(float(action), 0.0), 1.0)
    theta = math.pi * clipped / 3.0 + 2.0 * math.pi / 3.0
    return np.array([math.sin(theta), -math.cos(theta)], dtype=np.float64)


def treasure_value(distance: float) -> float:
    """The treasure at a seabed point ``distance`` from the origin: ``sqrt(25 - (d - 6)^2) + 1``.

    The seabed never comes closer than 1 to the origin, where the formula is 1; the distance is
    clamped to [1, 11] so that rounding just below 1 cannot produce a NaN.
    """
    clamped = min(max(distance, 1.0), 11.0)
    return math.sqrt(max(25.0 - (clamped - 6.0) ** 2, 0.0)) + 1.0


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def first_seabed_crossing(start: np.ndarray, end: np.ndarray) -> np.ndarray | None:
    """The first point along the segment ``start -> end`` that lies on the seabed, or None.

    Each seabed segment ``A -> B`` is intersected with the step by solving
    ``start + t * (end - start) = A + u * (B - A)``; of the hits with t and u in [0, 1] (widened by
    TOUCH_TOLERANCE so an exact touch counts) the smallest t is the first crossing. Outside the
    polyline's x range, [0, 4.6], there is no seabed and therefore no treasure.
    """
    step = end - start
    seabed_starts = SEABED[:-1]
    seabed_edges = SEABED[1:] - SEABED[:-1]
    denominators = _cross(np.broadcast_to(step, seabed_edges.shape), seabed_edges)
    offsets = seabed_starts - start
    parallel = np.abs(denominators) < 1e-12
    # A step parallel to a seabed segment can only run along it if it already lies on the seabed,
    # which the episode never allows (it ends on the first touch), so such segments are skipped.
    safe = np.where(parallel, 1.0, denominators)
    step_fraction = _cross(offsets, seabed_edges) / safe
    edge_fraction = _cross(offsets, np.broadcast_to(step, seabed_edges.shape)) / safe
    lo, hi = -TOUCH_TOLERANCE, 1.0 + TOUCH_TOLERANCE
    hits = ~parallel & (step_fraction >= lo) & (step_fraction <= hi) & (edge_fraction >= lo) & (edge_fraction <= hi)
    if not hits.any():
        return None
    first = int(np.flatnonzero(hits)[np.argmin(step_fraction[hits])])
    # Report the point on the seabed itself, not on the (possibly 1e-9 short) step.
    fraction = min(max(float(edge_fraction[first]), 0.0), 1.0)
    return seabed_starts[first] + fraction * seabed_edges[first]


class ContinuousConvexDST(gymnasium.Env[np.ndarray, np.ndarray], EzPickle):
    """Continuous convex Deep Sea Treasure: two objectives, time (-1 a step) and treasure.

    Observation: the position (x, depth), float32, a fresh array every call. Action: one float in
    [0, 1], clipped, mapped to the heading (see ``heading_step``). Reward: float32 ``[-1, treasure]``
    where treasure is 0 unless this step reached the seabed. On reaching it the agent stops at the
    crossing point. At most six steps; a miss returns (-6, 0) in total.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}  # noqa: RUF012 - Gymnasium reads it per instance

    def __init__(self, render_mode: str | None = None) -> None:
        EzPickle.__init__(self, render_mode=render_mode)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r} is not supported; choose from {self.metadata['render_modes']}"
            )
        self.render_mode = render_mode
        self.observation_space = spaces.Box(low=-np.inf, high=np.inf, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Box(low=0.0, high=1.0, shape=(1,), dtype=np.float32)
        # Declared the way mo-gymnasium environments declare theirs; the time objective's high is 0
        # rather than -1 so that normalising by (high - low) never divides by zero.
        self.reward_space = spaces.Box(
            low=np.array([-1.0, 0.0], dtype=np.float32),
            high=np.array([0.0, MAX_TREASURE], dtype=np.float32),
            dtype=np.float32,
        )
        self.reward_dim = 2
        # Kept in float64: the optimum ends a step exactly on the seabed, and float32 positions would
        # cost the exact front points several decimals.
        self._position = np.zeros(2, dtype=np.float64)
        self._path: list[np.ndarray] = [self._position.copy()]
        self._steps_taken = 0
        self._collected: float | None = None
        self._episode_over = True

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start at the origin. The dynamics are deterministic; the seed only seeds ``np_random``."""
        super().reset(seed=seed, options=options)
        self._position = np.zeros(2, dtype=np.float64)
        self._path = [self._position.copy()]
        self._steps_taken = 0
        self._collected = None
        self._episode_over = False
        return self._observation(), {}

    def step(self, action: Any) -> tuple[np.ndarray, np.ndarray, bool, bool, dict[str, Any]]:
        """Move one unit along the action's heading, collecting the treasure if the seabed is hit."""
        if self._episode_over:
            raise RuntimeError("step() called on a finished episode (or before reset()); call reset() first")
        value = np.asarray(action, dtype=np.float64).reshape(-1)
        if value.size != 1 or not np.isfinite(value[0]):
            raise ValueError(f"expected one finite action value, got {action!r}")
        start = self._position
        end = start + heading_step(float(value[0]))
        crossing = first_seabed_crossing(start, end)
        self._steps_taken += 1
        treasure = 0.0
        if crossing is not None:
            treasure = treasure_value(float(np.hypot(crossing[0], crossing[1])))
            end = crossing
            self._collected = treasure
        self._position = end
        self._path.append(end.copy())
        terminated = crossing is not None or self._steps_taken >= MAX_STEPS
        self._episode_over = terminated
        reward = np.array([-1.0, treasure], dtype=np.float32)
        return self._observation(), reward, terminated, False, {}

    def _observation(self) -> np.ndarray:
        # np.array copies: callers keep observations, and a view of the state would change under them.
        return np.array(self._position, dtype=np.float32)

    def render(self) -> np.ndarray | None:
        """An RGB frame (400x400x3 uint8): seabed, treasure values, the path so far, the submarine."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' at construction")
            return None
        return render_frame(self._path, self._steps_taken, self._collected)

    def close(self) -> None:
        """Nothing to release: frames are drawn off-screen with Pillow."""


_FRAME_SIZE = 400
_WORLD_MIN = -0.4
_WORLD_MAX = 6.0
_SEA = (173, 216, 230)
_DEEP_SEA = (120, 170, 200)
_SAND = (222, 196, 132)
_GOLD = (212, 160, 23)
_PATH = (40, 40, 120)
_SUBMARINE = (220, 30, 30)


def _to_pixels(point: np.ndarray) -> tuple[float, float]:
    scale = _FRAME_SIZE / (_WORLD_MAX - _WORLD_MIN)
    return (float(point[0]) - _WORLD_MIN) * scale, (float(point[1]) - _WORLD_MIN) * scale


def render_frame(path: list[np.ndarray], steps_taken: int, collected: float | None) -> np.ndarray:
    """Draw one frame with Pillow (no display, no pygame window) and return it as HxWx3 uint8."""
    from PIL import Image, ImageDraw, ImageFont  # imported here: only rendering needs Pillow

    image = Image.new("RGB", (_FRAME_SIZE, _FRAME_SIZE), _SEA)
    draw = ImageDraw.Draw(image)
    font = ImageFont.load_default()
    bottom = _WORLD_MAX + 1.0
    # Beyond the last vertex there is no seabed, hence no treasure: shade it as deeper water.
    draw.rectangle([_to_pixels(np.array([SEABED[-1, 0], _WORLD_MIN])), (_FRAME_SIZE, _FRAME_SIZE)], _DEEP_SEA)
    outline = [_to_pixels(p) for p in SEABED]
    floor = [_to_pixels(np.array([SEABED[-1, 0], bottom])), _to_pixels(np.array([SEABED[0, 0], bottom]))]
    draw.polygon(outline + floor, fill=_SAND)
    draw.line(outline, fill=(120, 90, 40), width=2)
    for vertex in SEABED:
        x, y = _to_pixels(vertex)
        draw.ellipse([x - 4, y - 4, x + 4, y + 4], fill=_GOLD, outline=(0, 0, 0))
        label = f"{treasure_value(float(np.hypot(vertex[0], vertex[1]))):.2f}"
        draw.text((x - 12, y + 7), label, fill=(0, 0, 0), font=font)  # below it, on the sand
    pixels = [_to_pixels(p) for p in path]
    if len(pixels) > 1:
        draw.line(pixels, fill=_PATH, width=2)
    for x, y in pixels[:-1]:
        draw.ellipse([x - 3, y - 3, x + 3, y + 3], fill=_PATH)
    x, y = pixels[-1]
    draw.ellipse([x - 6, y - 6, x + 6, y + 6], fill=_SUBMARINE, outline=(0, 0, 0))
    status = f"step {steps_taken}/{MAX_STEPS}"
    if collected is not None:
        status += f"  treasure {collected:.2f}"
    elif steps_taken >= MAX_STEPS:
        status += "  missed"
    draw.text((_FRAME_SIZE - 150, 8), status, fill=(0, 0, 0), font=font)
    return np.asarray(image, dtype=np.uint8).copy()
