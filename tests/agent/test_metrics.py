"""Indicators on fronts whose values are known by hand, and the shipped weights."""

from __future__ import annotations

import numpy as np
import pytest

from agent.envs import CCDST_REF_POINT, CCDST_TRUE_HYPERVOLUME, known_front
from agent.metrics import equally_spaced_weights, hypervolume, indicators


def test_hypervolume_of_a_staircase() -> None:
    # (1,3), (2,2), (3,1) over (0,0): 3 + 2 + 1 = 6 unit squares... as a union: 1*3 + 1*2 + 1*1 = 6
    assert hypervolume(np.array([[1, 3], [2, 2], [3, 1]]), np.array([0, 0])) == pytest.approx(6.0)
    # points not above the reference point add nothing
    assert hypervolume(np.array([[-1, 5]]), np.array([0, 0])) == 0.0


def test_true_ccdst_front_scores_perfectly() -> None:
    front = known_front("ccdst-v0")
    assert front is not None
    result = indicators(front, CCDST_REF_POINT, 50, front)
    assert result["hypervolume"] == pytest.approx(CCDST_TRUE_HYPERVOLUME)
    assert result["hypervolume_ratio"] == pytest.approx(1.0)
    assert result["igd"] == pytest.approx(0.0, abs=1e-12)
    assert result["additive_epsilon"] == pytest.approx(0.0, abs=1e-12)
    assert result["cardinality"] == 6


def test_a_missing_point_shows_in_every_indicator() -> None:
    front = known_front("ccdst-v0")
    assert front is not None
    partial = front[[0, 1, 2, 3, 5]]  # drop (-5, 5.899)
    result = indicators(partial, CCDST_REF_POINT, 50, front)
    # the dropped point's exclusive box: from treasure 5.583 to 5.899, time -6 to -5
    lost = (front[4, 1] - front[3, 1]) * 1.0
    assert result["hypervolume"] == pytest.approx(CCDST_TRUE_HYPERVOLUME - lost)
    assert result["igd"] == pytest.approx(np.min(np.linalg.norm(partial - front[4], axis=1)) / 6)
    # shifting by epsilon must make (-4, 5.58) or (-6, 6) cover (-5, 5.90)
    assert result["additive_epsilon"] == pytest.approx(min(front[4, 1] - front[3, 1], 1.0))
    assert result["cardinality"] == 5


def test_an_empty_front_scores_nothing_without_failing() -> None:
    front = known_front("ccdst-v0")
    result = indicators(np.zeros((0, 2)), CCDST_REF_POINT, 50, front)
    assert result["hypervolume"] == 0.0 and result["hypervolume_ratio"] == 0.0 and result["cardinality"] == 0
    for name in ("expected_utility", "igd", "additive_epsilon", "maximum_utility_loss"):
        assert np.isnan(result[name]), name
    # the same keys as a front with points, so tables and the run store line up
    assert result.keys() == indicators(front, CCDST_REF_POINT, 50, front).keys()
    assert indicators([], CCDST_REF_POINT).keys() == {"hypervolume", "expected_utility", "cardinality", "sparsity"}


def test_expected_utility_is_the_mean_best_weighted_sum() -> None:
    front = np.array([[1.0, 0.0], [0.0, 1.0]])
    weights = equally_spaced_weights(2, 50)
    expected = np.mean([max(w @ p for p in front) for w in weights])
    assert indicators(front, np.array([-1.0, -1.0]), 50)["expected_utility"] == pytest.approx(expected)


@pytest.mark.slow
@pytest.mark.parametrize(("dim", "n"), [(2, 50), (3, 50), (4, 50)])
def test_shipped_weights_equal_morl_baselines(dim: int, n: int) -> None:
    from morl_baselines.common.weights import equally_spaced_weights as computed

    np.testing.assert_allclose(np.array(equally_spaced_weights(dim, n)), np.array(computed(dim, n)), rtol=1e-12)
