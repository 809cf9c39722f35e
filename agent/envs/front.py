"""The true Pareto front of CCDST, derived from the seabed geometry, and the actions that reach it.

Shipped so that IGD and additive epsilon can be measured against the real front rather than against
the best front any run happened to find.

Derivation (objectives are (time, treasure), both maximised; time is minus the number of steps):

1. Upper bound. A path of k unit steps never gets farther than k from the origin (triangle
   inequality), and the treasure is collected at a point of that path, so an episode of k steps can
   collect at most the best treasure among seabed points within distance k.
2. The treasure ``sqrt(25 - (d - 6)^2) + 1`` increases with d up to d = 6, and the distance from the
   origin increases monotonically along the polyline, from 1 at its first vertex to 6.005 at its
   last. So for k = 1..6 the bound is attained by the seabed point at distance exactly k, and is
   worth ``sqrt(25 - (k - 6)^2) + 1``: 1, 4, 5, 1 + sqrt(21), 1 + sqrt(24), 6.
3. Achievability. k collinear steps along the ray to that point end exactly on it. The ray's angle
   off vertical lies in the allowed 0..60 degrees, and the sea above the seabed is convex (the
   polyline's slopes decrease, so it is the graph of a concave function), so the ray leaves the sea
   once, at that very point: the treasure is not collected earlier. ``ccdst_true_front`` checks
   both conditions with the environment's own crossing routine instead of assuming them.
4. The six points (-k, t_k) are mutually non-dominated because t_k strictly increases with k; any
   other return (a bent path, or a treasure short of distance k) is dominated by one of them, and a
   miss (-6, 0) is dominated by (-1, 1).

The front is discrete, six points, and convex (each extra step buys less treasure than the last).
Its hypervolume with respect to CCDST_REF_POINT (-7, 0) is
``6 + (1 + sqrt(24)) + (1 + sqrt(21)) + 5 + 4 + 1 = 18 + sqrt(21) + sqrt(24) ≈ 27.481555``.

A quirk of the published seabed: its vertices were rounded to two decimals, so vertices 2, 3 and 6
lie slightly beyond distance 2, 3 and 6 (2.0008, 3.0022, 6.0050) and cannot be reached in that many
steps; the optimal points sit just before them on the seabed, at distance exactly k.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np

from agent.envs.ccdst import MAX_STEPS, SEABED, first_seabed_crossing, treasure_value

#: Hypervolume reference point for CCDST (time, treasure), from DESIGN.md.
CCDST_REF_POINT = np.array([-7.0, 0.0])
CCDST_REF_POINT.setflags(write=False)
#: The true front's hypervolume at CCDST_REF_POINT, in closed form (see the module docstring).
CCDST_TRUE_HYPERVOLUME = 18.0 + math.sqrt(21.0) + math.sqrt(24.0)
#: ``ccdst_front_record()`` written out as JSON, for consumers that do not run Python (the frontend).
CCDST_FRONT_JSON = Path(__file__).parent / "data" / "ccdst_front.json"
#: The widest heading off vertical an action can choose (a = 0).
_MAX_HEADING_OFF_VERTICAL = math.pi / 3.0


def _seabed_points_at_distance(radius: float) -> list[np.ndarray]:
    """Where the circle of this radius around the origin meets the seabed polyline."""
    points = []
    for start, end in itertools.pairwise(SEABED):
        edge = end - start
        # |start + u * edge|^2 = radius^2 is a quadratic in u.
        a = float(edge @ edge)
        b = 2.0 * float(start @ edge)
        c = float(start @ start) - radius**2
        discriminant = b * b - 4.0 * a * c
        if discriminant < 0.0:
            continue
        for root in ((-b - math.sqrt(discriminant)) / (2 * a), (-b + math.sqrt(discriminant)) / (2 * a)):
            if 0.0 <= root <= 1.0:
                points.append(start + root * edge)
    return points


def _best_seabed_point_within(radius: float) -> np.ndarray:
    """The seabed point within ``radius`` of the origin holding the largest treasure.

    The distance along a segment is a convex function of the position on it, so over the part of a
    segment inside the disc the distance (and, below 6, the treasure) peaks at a vertex or where the
    segment meets the circle: those are the only candidates.
    """
    candidates = [vertex for vertex in SEABED if float(np.hypot(*vertex)) <= radius]
    candidates += _seabed_points_at_distance(radius)
    if not candidates:
        raise ValueError(f"no seabed point lies within distance {radius} of the origin")
    return max(candidates, key=lambda point: treasure_value(float(np.hypot(*point))))


def _check_reachable_by_straight_line(point: np.ndarray, steps: int) -> None:
    """Fail loudly if ``steps`` collinear steps towards ``point`` would not collect it first."""
    heading = math.atan2(float(point[0]), float(point[1]))
    if not 0.0 <= heading <= _MAX_HEADING_OFF_VERTICAL:
        raise RuntimeError(f"seabed point {point} lies outside the headings an action can choose")
    direction = point / float(np.hypot(*point))
    crossing = first_seabed_crossing(np.zeros(2), steps * direction)
    if crossing is None or not np.allclose(crossing, point, atol=1e-9):
        raise RuntimeError(f"the ray to {point} crosses the seabed first at {crossing}")


def _non_dominated(points: np.ndarray) -> np.ndarray:
    keep = [not any(np.all(other >= point) and np.any(other > point) for other in points) for point in points]
    return points[np.array(keep)]


def _front_solutions() -> list[tuple[int, np.ndarray, float]]:
    """(steps, treasure position, treasure) for each candidate k = 1..MAX_STEPS."""
    solutions = []
    for steps in range(1, MAX_STEPS + 1):
        point = _best_seabed_point_within(float(steps))
        _check_reachable_by_straight_line(point, steps)
        solutions.append((steps, point, treasure_value(float(np.hypot(*point)))))
    return solutions


def ccdst_true_front() -> np.ndarray:
    """The true Pareto front of CCDST as an (n, 2) array of (-steps, treasure), sorted by steps.

    Six points: (-1, 1), (-2, 4), (-3, 5), (-4, 1 + sqrt(21)), (-5, 1 + sqrt(24)), (-6, 6);
    hypervolume at (-7, 0) is 18 + sqrt(21) + sqrt(24) ≈ 27.481555. See the module docstring for
    why these are optimal and reachable.
    """
    returns = np.array([(-float(steps), treasure) for steps, _, treasure in _front_solutions()])
    return _non_dominated(returns)


def ccdst_front_positions() -> np.ndarray:
    """Where on the seabed each front point's treasure lies, row-aligned with ``ccdst_true_front``."""
    front = ccdst_true_front()
    by_steps = {steps: point for steps, point, _ in _front_solutions()}
    return np.array([by_steps[round(-time)] for time in front[:, 0]])


def _action_for_heading(heading_off_vertical: float) -> np.float32:
    """The float32 action whose heading is the given angle, rounded towards the vertical.

    Rounding towards a = 1 turns the ray slightly towards the vertical, so it meets the seabed a
    hair closer than distance k and the k-th step still reaches it; rounding the other way would
    stop the k-th step about 1e-7 short of the seabed and miss the treasure.
    """
    exact = 1.0 - 3.0 * heading_off_vertical / math.pi
    action = np.float32(exact)
    if float(action) < exact:
        action = np.nextafter(action, np.float32(1.0))
    return np.float32(min(max(float(action), 0.0), 1.0))


def ccdst_actions_for_front() -> list[np.ndarray]:
    """An action sequence reaching each front point, row-aligned with ``ccdst_true_front``.

    Each is a (steps, 1) float32 array repeating one heading: the straight line to the treasure.
    Played in the environment it returns the front point to within about 1e-6 on the treasure.
    """
    sequences = []
    for point in ccdst_front_positions():
        steps = round(float(np.hypot(*point)))
        action = _action_for_heading(math.atan2(float(point[0]), float(point[1])))
        sequences.append(np.full((steps, 1), action, dtype=np.float32))
    return sequences


def ccdst_front_record() -> dict[str, Any]:
    """The front as plain JSON-ready data; ``data/ccdst_front.json`` is this, written out."""
    return {
        "env_id": "ccdst-v0",
        "objectives": ["time", "treasure"],
        "maximise": True,
        "reference_point": CCDST_REF_POINT.tolist(),
        "hypervolume": CCDST_TRUE_HYPERVOLUME,
        "points": ccdst_true_front().tolist(),
        "treasure_positions": ccdst_front_positions().tolist(),
        "method": "k collinear unit steps to the seabed point at distance exactly k, k = 1..6; see agent/envs/front.py",
    }
