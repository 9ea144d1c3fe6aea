"""Paired comparisons of evaluation folders (``fastsmartway compare A B [C ...]``,
``docs/evaluation.md``, "Comparing runs").

Rows are paired by ``(episode_id, run)``; a pair counts when both rows were scored (an error row
on either side drops it, and says so). Each metric gets the two means, their difference B - A
and a paired bootstrap interval of the per-episode differences (an episode's runs resampled
together); success also gets McNemar's exact test on the discordant pairs. With more than two
folders each is compared with the first.
"""

from __future__ import annotations

import json
import math
import os
import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import DatasetError
from .intervals import bootstrap_ci, mcnemar_p, per_episode
from .report import Report
from .results import EpisodeRow

__all__ = [
    "LABELS",
    "METRICS",
    "ComparisonError",
    "compare_folders",
    "comparisons_of",
    "load_run",
    "markdown",
    "write_comparison",
]

METRICS = ("success", "spl", "ndtw", "sdtw", "oracle_success", "navigation_error", "path_length")
"""The metrics compared, in the report's units (fractions; NE and TL in metres)."""
LABELS = {"success": "SR", "spl": "SPL", "ndtw": "nDTW", "sdtw": "SDTW", "oracle_success": "OSR",
           "navigation_error": "NE (m)", "path_length": "TL (m)"}  # fmt: skip
_RULE = ("protocol", "distance", "success_distance", "require_stop", "comparison", "dtw")
"""What makes two reports' success rules the same (their scores comparable)."""
MAX_REPORT_BYTES = 256 * 1024 * 1024


class ComparisonError(DatasetError):
    """Two folders cannot be compared as they stand (other episodes, other success rules)."""


@dataclass(frozen=True)
class Run:
    """One evaluation folder: its report (rows, rule, settings)."""

    folder: str
    report: Report

    def rule(self) -> dict[str, Any]:
        return {name: getattr(self.report, name) for name in _RULE}

    def sampling(self) -> dict[str, Any]:
        sampling = self.report.settings.get("sampling")
        return dict(sampling) if isinstance(sampling, dict) else {}

    def keys(self) -> set[tuple[str, int]]:
        return {(str(r.episode_id), r.run) for r in self.report.rows}


def load_run(folder: str | os.PathLike[str]) -> Run:
    """The folder's ``report.json`` (what ``eval`` writes).

    Raises:
        DatasetError: no report there, or one that is too large or not a report.
    """
    path = Path(folder) / "report.json"
    if not path.is_file():
        raise DatasetError(f"{folder}: no report.json (an eval output folder is expected)")
    if path.stat().st_size > MAX_REPORT_BYTES:
        raise DatasetError(f"{path}: over {MAX_REPORT_BYTES} bytes")
    try:
        report = Report.model_validate_json(path.read_text(encoding="utf-8"))
    except ValueError as err:
        raise DatasetError(f"{path}: not a report ({str(err).splitlines()[0]})") from err
    return Run(os.fspath(folder), report)


@dataclass
class Comparison:
    """One folder against the first: the pairs, each metric's means, difference and interval."""

    folders: list[str]
    pairs: int
    metrics: dict[str, dict[str, Any]]
    dropped: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"folders": self.folders, "pairs": self.pairs, "metrics": self.metrics,
                "dropped": self.dropped, "notes": self.notes}  # fmt: skip


def _value(row: EpisodeRow, name: str) -> float | None:
    value = getattr(row, name)
    return None if value is None or not math.isfinite(value) else float(value)


def _metric(
    pairs: dict[tuple[str, int], tuple[EpisodeRow, EpisodeRow]], name: str
) -> dict[str, Any] | None:
    values = {k: (_value(a, name), _value(b, name)) for k, (a, b) in pairs.items()}
    kept = {k: (a, b) for k, (a, b) in values.items() if a is not None and b is not None}
    if not kept:
        return None
    mean_a = statistics.fmean(a for a, _ in kept.values())
    mean_b = statistics.fmean(b for _, b in kept.values())
    diff = mean_b - mean_a
    low, high = bootstrap_ci(per_episode({k: b - a for k, (a, b) in kept.items()}))
    # a percentile interval of a very skewed difference can miss the observed one: widened
    out: dict[str, Any] = {"a": mean_a, "b": mean_b, "diff": diff,
                           "ci95": [min(low, diff), max(high, diff)], "pairs": len(kept)}  # fmt: skip
    if name == "success":
        a_only = sum(1 for a, b in kept.values() if a >= 0.5 > b)
        b_only = sum(1 for a, b in kept.values() if b >= 0.5 > a)
        out["mcnemar"] = {"a_only": a_only, "b_only": b_only, "p": mcnemar_p(a_only, b_only)}
    return out


def _compare(first: Run, other: Run, common: bool) -> Comparison:
    keys_a, keys_b = first.keys(), other.keys()
    notes: list[str] = []
    dropped = {"not_in_both": len(keys_a ^ keys_b), "errors": 0}
    if keys_a != keys_b and not common:
        raise ComparisonError(
            f"{first.folder} and {other.folder} hold other episodes ({len(keys_a - keys_b)} "
            f"only in the first, {len(keys_b - keys_a)} only in the second); pass --common to "
            "compare the episodes both hold"
        )
    rows_a = {(str(r.episode_id), r.run): r for r in first.report.rows}
    rows_b = {(str(r.episode_id), r.run): r for r in other.report.rows}
    pairs = {}
    for key in sorted(keys_a & keys_b):
        a, b = rows_a[key], rows_b[key]
        if a.error is not None or b.error is not None:
            dropped["errors"] += 1
            continue
        pairs[key] = (a, b)
    if dropped["not_in_both"]:
        notes.append(f"{dropped['not_in_both']} rows not in both folders were dropped (--common)")
    if dropped["errors"]:
        notes.append(f"{dropped['errors']} pairs with an error row on either side were dropped")
    if first.sampling() != other.sampling():
        notes.append(f"the model's sampling differs: {first.sampling()} against {other.sampling()}")
    metrics = {name: m for name in METRICS if (m := _metric(pairs, name)) is not None}
    return Comparison([first.folder, other.folder], len(pairs), metrics, dropped, notes)


def compare_folders(
    folders: Sequence[str | os.PathLike[str]], *, common: bool = False
) -> dict[str, Any]:
    """Every folder after the first compared with the first: ``compare.json``'s content.

    Raises:
        ComparisonError: fewer than two folders, other success rules (rescore one first), or
            other episodes without ``common`` (``common`` never lifts a rule refusal).
        DatasetError: a folder without a readable report.
    """
    if len(folders) < 2:
        raise ComparisonError("compare needs two folders or more")
    runs = [load_run(f) for f in folders]
    first = runs[0]
    for other in runs[1:]:
        if other.rule() != first.rule():
            differ = [k for k in _RULE if first.rule()[k] != other.rule()[k]]
            raise ComparisonError(
                f"{first.folder} and {other.folder} were scored under other success rules "
                f"({', '.join(f'{k}: {first.rule()[k]} against {other.rule()[k]}' for k in differ)});"
                f" rescore one first: fastsmartway eval --rescore {other.folder} --protocol "
                f"{first.rule()['protocol'] or 'vlnce'}"
            )
    comparisons = [_compare(first, other, common) for other in runs[1:]]
    if len(comparisons) == 1:
        return {"folders": [r.folder for r in runs], **comparisons[0].to_dict()}
    return {"folders": [r.folder for r in runs], "comparisons": [c.to_dict() for c in comparisons]}


def comparisons_of(result: dict[str, Any]) -> list[dict[str, Any]]:
    """The comparison objects of ``compare.json``'s content (one, or its ``comparisons``)."""
    comparisons: list[dict[str, Any]] = result.get("comparisons", [result])
    return comparisons


def markdown(result: dict[str, Any]) -> str:
    """``compare.md``: per comparison, each metric's means (x100 for the fractions, as
    report.md prints them), the difference with its interval, McNemar's test, and the notes."""
    lines = ["# Comparison", ""]
    for c in comparisons_of(result):
        a, b = c["folders"]
        lines += [f"## {b} against {a}", "", f"{c['pairs']} pairs.", "",
                  "| metric | A | B | B - A [95% interval] |", "|---|---|---|---|"]  # fmt: skip
        for name, m in c["metrics"].items():
            k = 1.0 if name in ("navigation_error", "path_length") else 100.0
            low, high = m["ci95"]
            lines.append(f"| {LABELS[name]} | {m['a'] * k:.2f} | {m['b'] * k:.2f} | "
                         f"{m['diff'] * k:+.2f} [{low * k:+.2f}, {high * k:+.2f}] |")  # fmt: skip
        mc = c["metrics"].get("success", {}).get("mcnemar")
        if mc:
            lines += ["", f"McNemar (success): {mc['a_only']} episodes succeed only in A, "
                      f"{mc['b_only']} only in B; exact two-sided p = {mc['p']:.4g}."]  # fmt: skip
        lines += [f"- {note}" for note in c["notes"]]
        lines.append("")
    return "\n".join(lines)


def write_comparison(result: dict[str, Any], out: str | os.PathLike[str]) -> list[Path]:
    """``compare.json`` and ``compare.md`` into ``out`` (``compare.html`` is the viewer's,
    :func:`fastsmartway.report_page.write_compare_page`); their paths."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / "compare.json", folder / "compare.md"]
    paths[0].write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    paths[1].write_text(markdown(result), encoding="utf-8")
    return paths
