"""Evaluation: R2R-CE episodes, VLN-CE's metrics and a concurrent runner with resume.

A robot stack never needs this subpackage; it builds on the navigator
(``docs/architecture.md``). The root package re-exports its main names. The runner is in
parts: ``scoring`` (the rule and the metrics of one path), ``results`` (rows and the results
file), ``schedule`` (executor, cap, dead workers), ``report`` (aggregation, Markdown) and
``runner`` (one episode, and ``evaluate`` over them).
"""

from __future__ import annotations

from . import metrics
from .r2r import load_r2r_ce
from .report import Report
from .results import EpisodeRow
from .runner import Environment, evaluate, run_episode
from .scoring import Scoring

__all__ = [
    "Environment",
    "EpisodeRow",
    "Report",
    "Scoring",
    "evaluate",
    "load_r2r_ce",
    "metrics",
    "run_episode",
]
