"""Compare exact DTW (fastsmartway.eval.metrics.dtw) with fastdtw (VLN-CE's default, radius 1).

fastdtw is an optional extra: ``pip install "fastsmartway[fastdtw]"`` first, then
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

# the real ground truth: the 100 val-unseen episodes shipped in tests/data
from pathlib import Path  # noqa: E402

from fastsmartway.eval import load_r2r_ce  # noqa: E402
from fastsmartway.eval.metrics import ndtw  # noqa: E402

data = Path(__file__).resolve().parent.parent / "tests" / "data"
episodes = load_r2r_ce(data / "r2r_ce_opennav100.json.gz", data / "r2r_ce_opennav100_gt.json.gz")
for name, make in (
    ("R2R's sparse reference path", lambda e: list(e.reference_path)),
    (
        "a straight walk to the goal, 0.25 m a step",
        lambda e: [
            tuple(
                np.array(e.start_position)
                + (np.array(e.goal_position) - np.array(e.start_position)) * k / n
            )
            for n in [
                max(
                    1,
                    int(
                        np.linalg.norm(np.array(e.goal_position) - np.array(e.start_position))
                        / 0.25
                    ),
                )
            ]
            for k in range(n + 1)
        ],
    ),
):
    exact = np.array([ndtw(make(e), e.gt_locations) for e in episodes])
    approx = np.array([ndtw(make(e), e.gt_locations, mode="fastdtw") for e in episodes])
    print(
        f"100 R2R-CE episodes, {name} against the dense ground truth: nDTW exact {exact.mean():.4f}, "
        f"fastdtw {approx.mean():.4f}; episodes that differ {int((np.abs(exact - approx) > 1e-9).sum())}, "
        f"largest gap {np.abs(exact - approx).max():.4f}"
    )
