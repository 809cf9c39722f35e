"""Indicators of a learned front, from well-kept libraries.

Hypervolume, IGD and additive epsilon come from moocore; expected utility, sparsity, cardinality
and maximum utility loss from morl-baselines' `performance_indicators`, the module the thesis
reported with; the equally spaced weights from morl-baselines too. All objectives are maximised.
Nothing is derived by hand except the dictionary that bundles them.
"""

from __future__ import annotations

import json
import math
from functools import lru_cache
from pathlib import Path

import moocore
import numpy as np
from morl_baselines.common import performance_indicators as pi

from agent.buffer import non_dominated_mask

# morl-baselines computes its weights with pymoo's Riesz-energy method: 3.6 s for 4 objectives, paid
# by every process that evaluates. The common (dim, n) pairs are shipped precomputed; a test checks
# that they equal what morl-baselines computes. Its weights module is imported only for a pair not
# shipped: importing it imports pymoo's reference directions and scipy, 0.2-0.3 s of every process.
SHIPPED_WEIGHTS = Path(__file__).parent / "data" / "equally_spaced_weights.json"


@lru_cache(maxsize=1)
def _shipped() -> dict[str, list[list[float]]]:
    return json.loads(SHIPPED_WEIGHTS.read_text())["weights"]


@lru_cache(maxsize=32)
def _weights(dim: int, n: int) -> tuple[np.ndarray, ...]:
    table = _shipped().get(f"{dim},{n}")
    if table is None:
        from morl_baselines.common.weights import equally_spaced_weights as computed

        table = computed(dim, n)
    return tuple(np.asarray(w, dtype=np.float64) for w in table)


def equally_spaced_weights(dim: int, n: int) -> list[np.ndarray]:
    """morl-baselines' equally spaced weights on the simplex (fixed seed, so every agent gets the same)."""
    return list(_weights(dim, n))


def hypervolume(front: np.ndarray, ref_point: np.ndarray) -> float:
    """Hypervolume dominated by `front` above `ref_point` (points not above it add nothing)."""
    front = np.atleast_2d(np.asarray(front, dtype=np.float64))
    if front.size == 0:
        return 0.0
    ref = np.asarray(ref_point, dtype=np.float64)
    inside = np.all(front > ref, axis=1)
    if not inside.any():
        return 0.0
    return float(moocore.hypervolume(front[inside], ref=ref, maximise=True))


def expected_utility(front: np.ndarray, weights: list[np.ndarray]) -> float:
    return float(pi.expected_utility(list(np.asarray(front, dtype=np.float64)), weights_set=weights))


def igd(front: np.ndarray, known_front: np.ndarray) -> float:
    """Mean distance from each point of the known front to the nearest learned point."""
    return float(
        moocore.igd(np.asarray(front, dtype=np.float64), ref=np.asarray(known_front, dtype=np.float64), maximise=True)
    )


def additive_epsilon(front: np.ndarray, known_front: np.ndarray) -> float:
    """Smallest shift that makes the learned front weakly dominate the known one."""
    return float(
        moocore.epsilon_additive(
            np.asarray(front, dtype=np.float64), ref=np.asarray(known_front, dtype=np.float64), maximise=True
        )
    )


def pareto_front(points: np.ndarray) -> np.ndarray:
    """The distinct non-dominated points of a set."""
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    if points.size == 0:
        return points
    return np.unique(points[non_dominated_mask(points)], axis=0)


def indicators(
    achieved_returns: np.ndarray,
    ref_point: np.ndarray,
    num_weights: int = 50,
    known_front: np.ndarray | None = None,
) -> dict[str, float]:
    """Every indicator of the front formed by `achieved_returns` (dominated points are dropped). An
    empty front (a checkpoint whose front holds no point) covers no hypervolume and has no utility:
    hypervolume and its ratio 0, expected utility and the distances to a known front NaN."""
    dim = np.asarray(ref_point).size
    front = pareto_front(np.asarray(achieved_returns, dtype=np.float64).reshape(-1, dim))
    some = len(front) > 0
    weights = equally_spaced_weights(dim, num_weights)
    result: dict[str, float] = {
        "hypervolume": hypervolume(front, ref_point),
        "expected_utility": expected_utility(front, weights) if some else math.nan,
        "cardinality": float(len(front)),
        "sparsity": float(pi.sparsity(list(front))) if len(front) > 1 else 0.0,
    }
    if known_front is not None:
        known = np.asarray(known_front, dtype=np.float64)
        result["igd"] = igd(front, known) if some else math.nan
        result["additive_epsilon"] = additive_epsilon(front, known) if some else math.nan
        loss = pi.maximum_utility_loss(list(front), list(known), weights_set=np.array(weights)) if some else math.nan
        result["maximum_utility_loss"] = float(loss)
        known_hv = hypervolume(known, ref_point)
        result["hypervolume_ratio"] = result["hypervolume"] / known_hv if known_hv > 0 else math.nan
    return result
