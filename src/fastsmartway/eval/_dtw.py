"""numba kernel of exact dynamic time warping (private; see fastsmartway.metrics)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def dtw_distance(query, reference):
    """Exact DTW with Euclidean cost between ``(n, d)`` and ``(m, d)`` float64 arrays.

    ``D[i, j] = |q_i - r_j| + min(D[i-1, j], D[i, j-1], D[i-1, j-1])``, returned
    ``D[n-1, m-1]``. O(n * m) time, two rows of O(m) memory.
    """
    n = query.shape[0]
    m = reference.shape[0]
    dims = query.shape[1]
    previous = np.full(m, np.inf)
    current = np.empty(m)
    for i in range(n):
        for j in range(m):
            total = 0.0
            for k in range(dims):
                diff = query[i, k] - reference[j, k]
                total += diff * diff
            cost = math.sqrt(total)
            if i == 0 and j == 0:
                best = 0.0
            else:
                best = np.inf
                if i > 0:
                    best = min(best, previous[j])
                    if j > 0:
                        best = min(best, previous[j - 1])
                if j > 0:
                    best = min(best, current[j - 1])
            current[j] = cost + best
        previous, current = current, previous
    return previous[m - 1]
