"""Compare exact DTW (fastsmartway.eval.metrics.dtw) with fastdtw (VLN-CE's default, radius 1).

fastdtw is not a dependency: ``pip install fastdtw`` first, then
``python benchmarks/compare_fastdtw.py``. Figures are in docs/evaluation.md.
"""

import math

import numpy as np
from fastdtw import fastdtw

from fastsmartway.eval.metrics import dtw


def euclid(a, b):
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)))


ref = [(0.25 * i, 0.0, 0.0) for i in range(41)]
path = [(0.0, 0.0, 0.0)] + [(1.0 * k, 0.8 * (-1) ** k, 0.0) for k in range(1, 11)]
exact = dtw(path, ref)
approx, _ = fastdtw(np.array(path), np.array(ref), dist=euclid)
print(
    f"zig-zag: exact DTW {exact:.3f}, fastdtw {approx:.3f}; nDTW exact {math.exp(-exact / (41 * 3)):.4f}, "
    f"fastdtw {math.exp(-approx / (41 * 3)):.4f}"
)
worst = (0.0, None)
gaps = []
for seed in range(200):
    r = np.random.default_rng(seed)
    n, m = r.integers(5, 30), r.integers(10, 60)
    p = np.cumsum(r.normal(0, 1, (n, 3)) * [1, 1, 0], axis=0)
    q = np.cumsum(r.normal(0, 1, (m, 3)) * [1, 1, 0], axis=0)
    e = dtw(p, q)
    a, _ = fastdtw(p, q, dist=euclid)
    gaps.append((a - e) / e)
    ne, na = math.exp(-e / (m * 3)), math.exp(-a / (m * 3))
    if ne - na > worst[0]:
        worst = (ne - na, seed)
print(
    f"200 random walks: fastdtw >= exact always: {min(gaps) >= -1e-9}; median overestimate {100 * np.median(gaps):.1f}%, "
    f"max {100 * max(gaps):.1f}%; largest nDTW gap {worst[0]:.4f} (seed {worst[1]})"
)
