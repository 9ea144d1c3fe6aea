"""How sure a report is: 95% intervals on every metric and paired comparisons of two runs
(``docs/evaluation.md``, "Intervals" and "Comparing runs").

- A rate of one run (SR, OSR): the Wilson score interval, z = 1.96, no continuity correction,
  over the finished rows.
- Any other metric, and every metric over several runs: a percentile bootstrap over episodes
  (2,000 resamples, seeded), an episode's runs resampled together.
- A paired comparison: the same bootstrap over the per-episode differences of matched rows, and
  for success McNemar's exact two-sided binomial test on the discordant pairs.

The same values always give the same interval (a fixed seed).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

__all__ = [
    "RESAMPLES",
    "SEED",
    "Z95",
    "bootstrap_ci",
    "mcnemar_p",
    "resolvable_sr_difference",
    "wilson_ci",
]

Z95 = 1.96
"""The normal quantile of a two-sided 95% interval."""
RESAMPLES = 2000
"""Bootstrap resamples of every interval."""
SEED = 20261221
"""The bootstrap's seed: the same rows always give the same interval."""


def wilson_ci(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of ``successes`` out of ``n`` (no continuity correction);
    (0, 1) when ``n`` is 0."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    denominator = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denominator
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denominator
    return max(0.0, centre - half), min(1.0, centre + half)


def bootstrap_ci(
    clusters: Sequence[Sequence[float]], resamples: int = RESAMPLES, seed: int = SEED
) -> tuple[float, float]:
    """The percentile bootstrap 95% interval of the mean of every value, resampling the
    ``clusters`` (an episode's values over its runs) with replacement and keeping each whole.
    A single value's interval is that value; no values: (nan, nan)."""
    kept = [np.asarray(c, np.float64) for c in clusters if len(c)]
    if not kept:
        return math.nan, math.nan
    sums = np.array([c.sum() for c in kept])
    counts = np.array([c.size for c in kept], np.float64)
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(kept), size=(resamples, len(kept)))
    means = sums[picks].sum(axis=1) / counts[picks].sum(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return float(low), float(high)


def mcnemar_p(a_only: int, b_only: int) -> float:
    """McNemar's exact test: the two-sided binomial p-value of ``a_only`` against ``b_only``
    discordant pairs under p = 0.5 (1 when there are none)."""
    n = a_only + b_only
    if n == 0:
        return 1.0
    k = min(a_only, b_only)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def resolvable_sr_difference(n: int, sr: float, z: float = Z95) -> float:
    """The smallest SR difference two independent runs of ``n`` episodes each can tell apart at
    95% near a rate ``sr``: the half-width of the difference's interval,
    z * sqrt(2 sr (1 - sr) / n) (a fraction; 0.5 stands in when ``sr`` is 0 or 1)."""
    if n <= 0:
        return math.nan
    p = sr if 0.0 < sr < 1.0 else 0.5
    return z * math.sqrt(2.0 * p * (1.0 - p) / n)


def per_episode(values: Mapping[tuple[str, int], float]) -> list[list[float]]:
    """Values keyed by (episode id, run), grouped into one cluster per episode (sorted)."""
    clusters: dict[str, list[float]] = {}
    for (episode, _run), value in sorted(values.items()):
        clusters.setdefault(episode, []).append(value)
    return list(clusters.values())
