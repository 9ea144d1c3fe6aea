"""VLN-CE metrics against hand-computed vectors, properties (hypothesis) and a naive DTW twin."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, strategies as st

from fastsmartway import InvalidInputError
from fastsmartway.eval.metrics import (
    dtw,
    euclidean_distance,
    navigation_error,
    ndtw,
    oracle_success,
    path_length,
    sdtw,
    spl,
    success,
)


def line(*xs, y=0.0):
    return [(float(x), float(y), 0.0) for x in xs]


def naive_dtw(p, r):
    """Full-matrix DTW, straight from the definition."""
    p, r = np.asarray(p, float), np.asarray(r, float)
    D = np.full((len(p) + 1, len(r) + 1), np.inf)
    D[0, 0] = 0.0
    for i in range(1, len(p) + 1):
        for j in range(1, len(r) + 1):
            cost = np.linalg.norm(p[i - 1] - r[j - 1])
            D[i, j] = cost + min(D[i - 1, j], D[i, j - 1], D[i - 1, j - 1])
    return D[len(p), len(r)]


def test_following_the_ground_truth_exactly():
    """An agent on the reference path: DTW 0, nDTW 1, SPL 1, SR 1."""
    reference = line(0, 1, 2, 3, 4)
    assert dtw(reference, reference) == 0.0
    assert ndtw(reference, reference) == 1.0
    tl = path_length(reference)
    assert tl == 4.0
    sr = success(navigation_error(reference[-1], reference[-1], euclidean_distance), True)
    assert sr == 1.0
    assert spl(sr, 4.0, tl) == 1.0
    assert sdtw(sr, 1.0) == 1.0


def test_parallel_path_offset_by_one_metre():
    """Starting on the path, then 1 m to the side over 4 m: DTW 4.0, nDTW exp(-4/15)."""
    reference = line(0, 1, 2, 3, 4)
    path = [(0.0, 0.0, 0.0), *line(1, 2, 3, 4, y=1.0)]
    assert dtw(path, reference) == pytest.approx(4.0)
    assert ndtw(path, reference) == pytest.approx(math.exp(-4.0 / 15.0))


def test_stopping_exactly_three_metres_short():
    """NE = 3.0: SR 0 under VLN-CE (strict <), 1 under the <= variant; no stop: 0 unless stop is not required."""
    ne = navigation_error((0.0, 0.0, 0.0), (3.0, 0.0, 0.0), euclidean_distance)
    assert ne == 3.0
    assert success(ne, True) == 0.0
    assert success(ne, True, inclusive=True) == 1.0
    assert success(2.0, False) == 0.0
    assert success(2.0, False, require_stop=False) == 1.0
    assert success(3.0, False, require_stop=False, inclusive=True) == 1.0


def test_duplicates_from_turning_in_place_do_not_count():
    """Repeated positions (turns without motion) change neither nDTW nor TL."""
    reference = line(0, 1, 2, 3)
    turning = [reference[0]] * 4 + [reference[1]] * 3 + reference[2:]
    assert ndtw(turning, reference) == 1.0
    assert path_length(turning) == path_length(reference)
    assert dtw([reference[0]] * 3 + reference[1:], reference) == 0.0


def test_single_point_trajectory():
    """An agent that never moves: TL 0, SPL 0 unless already there, nDTW by the distance to each reference point."""
    reference = line(0, 1, 2)
    stay = [(0.0, 0.0, 0.0)]
    assert path_length(stay) == 0.0
    assert dtw(stay, reference) == pytest.approx(0.0 + 1.0 + 2.0)
    assert ndtw(stay, reference) == pytest.approx(math.exp(-3.0 / 9.0))
    assert spl(0.0, 2.0, 0.0) == 0.0
    assert spl(1.0, 0.0, 0.0) == 1.0


def test_oracle_success_uses_any_position():
    """OSR is 1 when the path passed within 3 m, even if it ended far away."""
    goal = (10.0, 0.0, 0.0)
    path = line(0, 5, 8, 2)
    assert oracle_success(path, goal, euclidean_distance) == 1.0
    assert oracle_success(line(0, 5, 7), goal, euclidean_distance) == 0.0
    assert oracle_success(line(0, 7), goal, euclidean_distance, inclusive=True) == 1.0


def test_injected_distance_is_used():
    """navigation_error and oracle_success call the injected (geodesic) distance."""
    calls = []

    def geodesic(a, b):
        calls.append((tuple(a), tuple(b)))
        return 2.0 * euclidean_distance(a, b)

    assert navigation_error((0, 0, 0), (1, 0, 0), geodesic) == 2.0
    assert oracle_success(line(0, 1), (2.0, 0.0, 0.0), geodesic) == 1.0
    assert len(calls) == 3


def test_bad_positions_are_rejected():
    """Non-3-D, empty or non-finite positions raise InvalidInputError."""
    for bad in ([], [(0.0, 0.0)], [(0.0, math.nan, 0.0)], "path"):
        with pytest.raises(InvalidInputError):
            path_length(bad)
    with pytest.raises(InvalidInputError, match="distance"):
        navigation_error((0, 0, 0), (1, 0, 0), "geodesic")


points = st.lists(
    st.tuples(*(st.floats(-20, 20, allow_nan=False) for _ in range(3))), min_size=1, max_size=12
)


@given(points, points)
def test_dtw_agrees_with_the_naive_twin(p, r):
    """The numba O(m)-memory DTW equals the full-matrix definition."""
    assert dtw(p, r) == pytest.approx(naive_dtw(p, r), rel=1e-9, abs=1e-9)


@given(points, points)
def test_ndtw_in_unit_interval_and_one_only_for_identical_paths(p, r):
    """nDTW is in (0, 1]; it is 1 exactly when the de-duplicated path equals the reference."""
    value = ndtw(p, r)
    assert 0.0 < value <= 1.0
    dedup = [q for i, q in enumerate(p) if i == 0 or q != p[i - 1]]
    ref_dedup = [q for i, q in enumerate(r) if i == 0 or q != r[i - 1]]
    if dedup == ref_dedup:
        assert value == 1.0
    if value == 1.0:  # exp(-x) rounds to 1.0 only for x below float64's epsilon
        assert naive_dtw(dedup, r) / (len(r) * 3.0) < 2.3e-16
    assert ndtw(r, r) == 1.0


@given(points, st.floats(0.0, 30.0), st.booleans())
def test_spl_at_most_sr_and_tl_at_least_displacement(path, d0, stopped):
    """SPL <= SR and TL >= the straight-line distance from start to end."""
    tl = path_length(path)
    assert tl + 1e-9 >= euclidean_distance(path[0], path[-1])
    sr = success(1.0, stopped)
    assert spl(sr, d0, tl) <= sr + 1e-12
