"""Evaluation: R2R-CE episodes, VLN-CE's metrics and a concurrent runner with resume.

A robot stack never needs this subpackage; it builds on the navigator
(``docs/architecture.md``). The root package re-exports its main names.
"""

from __future__ import annotations

from . import metrics
from .r2r import load_r2r_ce
from .runner import Environment, EpisodeRow, Report, evaluate, run_episode

__all__ = [
    "Environment",
    "EpisodeRow",
    "Report",
    "evaluate",
    "load_r2r_ce",
    "metrics",
    "run_episode",
]
