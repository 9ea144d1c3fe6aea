"""The report of an evaluation: per-episode rows aggregated as the paper's Table II prints
them, with latency, tokens and cost; written as JSON and Markdown."""

from __future__ import annotations

import collections
import json
import math
import os
import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from .intervals import bootstrap_ci, per_episode, resolvable_sr_difference, wilson_ci
from .results import EpisodeRow
from .scoring import DistanceKind, Scoring

__all__ = ["INTERVALS_NOTE", "LABELS", "LEGEND", "METRES", "PERCENT", "Report"]

PERCENT = ("success", "spl", "ndtw", "sdtw", "oracle_success")
METRES = ("navigation_error", "path_length")
LABELS = {
    "success": "SR", "spl": "SPL", "ndtw": "nDTW", "sdtw": "SDTW", "oracle_success": "OSR",
    "navigation_error": "NE (m)", "path_length": "TL (m)",
}  # fmt: skip
"""Each metric's name as the reports print it (SR, SPL, nDTW, SDTW, OSR x100; NE, TL metres)."""

INTERVALS_NOTE = (
    "Intervals in brackets: 95% (Wilson for SR and OSR of one run, else a bootstrap over episodes)."
)
"""How the reports' intervals were computed, as report.md and report.html say it."""

LEGEND = {
    "navigation_error": "distance from the final position to the goal, by the injected distance "
    "(the simulator's geodesic)",
    "success": "1 when the agent called stop **and** NE < 3.0 m",
    "oracle_success": "1 when any visited position came within 3.0 m of the goal",
    "path_length": "sum of the Euclidean steps between consecutive positions",
    "spl": "SR * d0 / max(d0, TL), d0 the environment's start-goal geodesic distance "
    "(habitat-lab's at reset; the episode file's `info.geodesic_distance` is kept in the row as "
    "`episode_geodesic_m`, and used only when the environment finds the goal unreachable)",
    "ndtw": "exp(-DTW(P, R) / (len(R) * 3.0)), Euclidean cost, P the agent positions with "
    "consecutive duplicates removed, R the dense ground-truth `locations` (the sparse "
    "`reference_path` when an episode has none)",
    "sdtw": "SR * nDTW",
}
"""Each metric's definition under VLN-CE's rule, word for word docs/evaluation.md's "Metrics"
table (a test holds them equal); another preset changes the thresholds as its rule says."""


def _value(row: EpisodeRow, name: str) -> float | None:
    """A row's metric for the aggregate: an error row counts as a failure (0) in the fractions
    and not at all in the distances; an infinite NE (no path to the goal) is left out of the
    NE mean (``Report.unreachable`` counts it; its SR, SPL, SDTW are 0 as they should be)."""
    value = getattr(row, name)
    if value is None:
        return 0.0 if name in PERCENT else None
    return value if math.isfinite(value) else None


RATES = ("success", "oracle_success")
"""The metrics whose single-run interval is Wilson's (a rate of 0/1 outcomes)."""


def _ci95(rows: Sequence[EpisodeRow], name: str, runs: list[int]) -> list[float]:
    """The 95% interval of ``name`` (``eval.intervals``): Wilson for a rate of one run, else
    the bootstrap over episodes with each episode's runs kept together."""
    values = {(str(r.episode_id), r.run): v for r in rows if (v := _value(r, name)) is not None}
    if name in RATES and len(runs) == 1:
        low, high = wilson_ci(round(sum(values.values())), len(values))
    else:
        low, high = bootstrap_ci(per_episode(values))
    return [low, high]


def _aggregate(rows: Sequence[EpisodeRow], runs: list[int]) -> dict[str, dict[str, Any]]:
    """Per metric: the mean over runs of each run's mean, the sample std across runs, and the
    95% interval (``ci95``, in the mean's units)."""
    aggregate: dict[str, dict[str, Any]] = {}
    for name in PERCENT + METRES:
        per_run = []
        for run in runs:
            values = [v for r in rows if r.run == run and (v := _value(r, name)) is not None]
            if values:
                per_run.append(statistics.fmean(values))
        if per_run:
            std = statistics.stdev(per_run) if len(per_run) > 1 else 0.0
            aggregate[name] = {"mean": statistics.fmean(per_run), "std": std,
                               "ci95": _ci95(rows, name, runs)}  # fmt: skip
    return aggregate


def _latency(ok: Sequence[EpisodeRow]) -> dict[str, float]:
    steps = sum(r.steps for r in ok)

    def per_step(field: str) -> float:
        return sum(getattr(r, field) * r.steps for r in ok) / steps if steps else 0.0

    return {
        "perception_per_step": per_step("perception_s"),
        "inference_per_step": per_step("inference_s"),
        "total_per_step": per_step("step_total_s"),
        "steps_per_episode": steps / len(ok) if ok else 0.0,
    }


def _tokens(ok: Sequence[EpisodeRow]) -> dict[str, float]:
    return {
        "prompt": float(sum(r.prompt_tokens for r in ok)),
        "completion": float(sum(r.completion_tokens for r in ok)),
        "total": float(sum(r.total_tokens for r in ok)),
        "cached": float(sum(r.cached_tokens for r in ok)),
        "per_episode": sum(r.total_tokens for r in ok) / len(ok) if ok else 0.0,
        "tagging": float(sum(r.tagging_tokens for r in ok)),
        "tagging_calls": float(sum(r.tagging_calls for r in ok)),
    }


def _cost(rows: Sequence[EpisodeRow]) -> dict[str, float | None]:
    priced = [r.cost_usd for r in rows if r.cost_usd is not None]
    total_steps = sum(r.steps for r in rows)
    return {
        "total": sum(priced) if priced else None,
        "per_episode": sum(priced) / len(priced) if priced else None,
        "per_step": sum(priced) / total_steps if priced and total_steps else None,
        "unpriced_rows": float(sum(1 for r in rows if r.cost_usd is None and r.total_tokens)),
        "tagging": sum(r.tagging_cost_usd or 0.0 for r in rows),
    }


_BOTH_RULES = ("vlnce", "opennav")
"""The two rules every report gives SR, SPL and SDTW under: VLN-CE's (stop required, NE < 3 m)
and Open-Nav's (no stop needed, NE <= 3 m), which the paper says it follows."""


def _other_rules(ok: Sequence[EpisodeRow], scoring: Scoring) -> dict[str, dict[str, float]]:
    """SR, SPL and SDTW of the same rows under each rule of :data:`_BOTH_RULES`, recomputed
    from the rows' NE, stop, TL, start-goal distance and nDTW (means over all runs' rows)."""
    from .metrics import PROTOCOLS, success

    out: dict[str, dict[str, float]] = {}
    for name in _BOTH_RULES:
        rule = PROTOCOLS[name]
        sr, spls, sdtws = [], [], []
        for r in ok:
            assert r.navigation_error is not None
            assert r.path_length is not None
            value = success(r.navigation_error, r.stop_called, success_distance=rule.success_distance,
                            require_stop=rule.require_stop, inclusive=rule.inclusive)  # fmt: skip
            sr.append(value)
            d0 = r.start_goal_distance
            if d0 is not None and math.isfinite(d0) and max(d0, r.path_length) > 0:
                spls.append(value * d0 / max(d0, r.path_length))
            else:
                spls.append(value)
            sdtws.append(value * (r.ndtw or 0.0))
        if ok:
            out[name] = {"success": statistics.fmean(sr), "spl": statistics.fmean(spls),
                         "sdtw": statistics.fmean(sdtws)}  # fmt: skip
    return out


class Report(BaseModel):
    """Per-episode rows and their aggregate.

    ``aggregate`` holds, per metric, ``mean`` (the mean over runs of each run's
    mean over its finished episodes) and ``std`` (sample standard deviation
    across runs; 0 for one run). SR, SPL, nDTW, SDTW and OSR are fractions
    here; :meth:`markdown` prints them x100 as the paper does.
    """

    model_config = ConfigDict(frozen=True)

    rows: list[EpisodeRow]
    runs: int
    episodes: int
    finished: int
    errors: int
    distance: DistanceKind
    success_distance: float
    require_stop: bool
    comparison: Literal["<", "<="] = "<"
    protocol: str | None = None
    dtw: str = "exact"
    aggregate: dict[str, dict[str, Any]]
    latency_s: dict[str, float]
    tokens: dict[str, float]
    cost_usd: dict[str, float | None] = Field(default_factory=dict)
    settings: dict[str, Any] = Field(default_factory=dict)
    stopped: str | None = None
    aggregate_errors_as_failures: dict[str, dict[str, Any]] = Field(default_factory=dict)
    errors_as_failures: bool = False
    unreachable: int = 0
    resumed: int = 0
    retried: int = 0
    usage_unknown_steps: int = 0
    other_rules: dict[str, dict[str, float]] = Field(default_factory=dict)

    @property
    def headline(self) -> dict[str, dict[str, Any]]:
        """The aggregate the report leads with: error rows left out (the default), or counted
        as failures (``errors_as_failures``)."""
        return self.aggregate_errors_as_failures if self.errors_as_failures else self.aggregate

    def error_summary(self) -> tuple[str, int] | None:
        """The most common error (its class and message, one line) and how many rows had it."""
        errors = [r.error.splitlines()[0] for r in self.rows if r.error]
        if not errors:
            return None
        message, count = collections.Counter(errors).most_common(1)[0]
        return message, count

    @classmethod
    def from_rows(
        cls,
        rows: Sequence[EpisodeRow],
        scoring: Scoring,
        *,
        settings: dict[str, Any] | None = None,
        stopped: str | None = None,
        errors_as_failures: bool = False,
        resumed: int = 0,
        retried: int = 0,
    ) -> Report:
        """Aggregate ``rows`` scored by ``scoring``: error rows are left out of ``aggregate``
        and counted as failures in ``aggregate_errors_as_failures``."""
        ok = [r for r in rows if r.error is None]
        runs = sorted({r.run for r in rows}) or [0]
        rule = scoring.rule
        return cls(
            rows=list(rows),
            protocol=scoring.protocol,
            dtw=scoring.dtw,
            cost_usd=_cost(rows),
            settings=dict(settings or {}),
            stopped=stopped,
            runs=len(runs),
            episodes=len({r.episode_id for r in rows}),
            finished=len(ok),
            errors=len(rows) - len(ok),
            distance=scoring.distance,
            success_distance=rule.success_distance,
            require_stop=rule.require_stop,
            comparison="<=" if rule.inclusive else "<",
            aggregate=_aggregate(ok, runs),
            aggregate_errors_as_failures=_aggregate(rows, runs),
            errors_as_failures=errors_as_failures,
            unreachable=sum(1 for r in ok if not math.isfinite(r.navigation_error or 0.0)),
            resumed=resumed,
            retried=retried,
            usage_unknown_steps=sum(r.usage_unknown_steps for r in rows),
            other_rules=_other_rules(ok, scoring),
            latency_s=_latency(ok),
            tokens=_tokens(rows),
        )

    def header_lines(self) -> list[str]:
        """The report's opening sentences (Markdown): errors, episodes, the rule, the DTW, the
        motion profile, the runs note and both rules' figures."""
        rule = f"NE {self.comparison} {self.success_distance:g} m" + (
            " and stop called" if self.require_stop else " (stop not required)"
        )
        profile = (self.settings.get("config") or {}).get("motion_profile")
        ran = sorted({r.motion_profile for r in self.rows if r.motion_profile})
        profile = ", ".join(ran) if ran else profile  # what the navigators ran under
        lines = []
        summary = self.error_summary()
        if summary is not None:
            lines += [
                f"**{self.errors} of {len(self.rows)} episode runs ended on an infrastructure "
                f"error** and are not scored (a resumed run retries them). Most common "
                f"({summary[1]}): {summary[0][:300]}",
                "",
            ]
        lines.append(
            f"Episodes: {self.episodes} x {self.runs} run(s); finished {self.finished}, errors {self.errors}"
            f" (resumed from the results file: {self.resumed}; retried after an error: {self.retried}). "
            f"Distance to goal: {self.distance}; success ({self.protocol or 'custom'}): {rule}; "
            f"DTW: {self.dtw}" + (f"; motion profile: {profile}" if profile else "") + "."
        )
        if self.stopped:
            lines.append(f"Stopped early: {self.stopped}.")
        if self.runs < 4:
            lines.append(
                f"Averaged over {self.runs} run(s): the paper reports the mean of four runs "
                "(--runs 4)."
            )
        if self.other_rules:
            cells = "; ".join(
                f"{name}: SR {v['success'] * 100:.2f}, SPL {v['spl'] * 100:.2f}, "
                f"SDTW {v['sdtw'] * 100:.2f}"
                for name, v in self.other_rules.items()
            )
            lines.append(
                f"Under both rules the paper may follow, from the same rows: {cells}. The "
                f"headline rule is {self.protocol or 'custom'}. Each rule's SDTW here multiplies "
                "its own success by the nDTW the headline rule measured (the rules also differ "
                "in how nDTW is measured); `fastsmartway eval --rescore DIR --protocol NAME` "
                "gives a rule's own nDTW and SDTW."
            )
        return lines

    def metric_rows(self) -> tuple[list[str], list[tuple[str, str, list[str]]]]:
        """The metrics table as the reports print it: the column heads, then per metric its
        key, its label (``LABELS``) and its cells (x100 or metres, with the interval)."""
        head = "mean ± std [95% interval]" if self.runs > 1 else "value [95% interval]"
        both = self.errors > 0
        heads = [f"{head} (errors left out)", f"{head} (errors as failures)"] if both else [head]
        rows = []
        for name, label in LABELS.items():
            if name not in self.aggregate and name not in self.aggregate_errors_as_failures:
                continue
            cells = [self._cell(self.aggregate, name)]
            if both:
                cells.append(self._cell(self.aggregate_errors_as_failures, name))
            rows.append((name, label, cells))
        return heads, rows

    def _metrics_table(self) -> list[str]:
        heads, rows = self.metric_rows()
        lines = ["| metric | " + " | ".join(heads) + " |", "|---|" + "---|" * len(heads)]
        lines += [f"| {label} | " + " | ".join(cells) + " |" for _, label, cells in rows]
        lines.append(f"\n{INTERVALS_NOTE}")
        if self.resolvable():
            lines.append(str(self.resolvable()))
        if self.unreachable:
            lines.append(
                f"\nNE is the mean over episodes with a finite NE: {self.unreachable} ended where "
                "the goal is unreachable (NE = inf), counted as failures in SR, SPL and SDTW."
            )
        return lines

    def _cell(self, table: dict[str, dict[str, Any]], name: str) -> str:
        if name not in table:
            return "-"
        scale = 100.0 if name in PERCENT else 1.0
        mean, std = table[name]["mean"] * scale, table[name]["std"] * scale
        text = f"{mean:.2f} ± {std:.2f}" if self.runs > 1 else f"{mean:.2f}"
        ci = table[name].get("ci95")
        if ci and all(math.isfinite(c) for c in ci):
            text += f" [{ci[0] * scale:.2f}, {ci[1] * scale:.2f}]"
        return text

    def resolvable(self) -> str | None:
        """The smallest SR difference this many episodes can resolve, as a sentence."""
        sr = self.aggregate.get("success", {}).get("mean")
        if sr is None or not self.finished:
            return None
        n = max(1, self.finished // max(1, self.runs))
        gap = resolvable_sr_difference(n, sr) * 100
        return (f"With {n} episodes, two runs' SR must differ by about {gap:.1f} points to be "
                "told apart at 95% (near this SR; docs/evaluation.md, \"Intervals\").")  # fmt: skip

    def _episodes_table(self) -> list[str]:
        lines = [
            "| episode | run | success | NE (m) | SPL | nDTW | steps | tokens | cost ($) | error |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]

        def number(value: float | None, scale: float = 1.0) -> str:
            return "-" if value is None else f"{value * scale:.2f}"

        for r in self.rows:
            cost = "-" if r.cost_usd is None else f"{r.cost_usd:.4f}"
            error = "" if r.error is None else r.error.splitlines()[0][:120].replace("|", "/")
            lines.append(
                f"| {r.episode_id} | {r.run} | {number(r.success, 100)} | "
                f"{number(r.navigation_error)} | {number(r.spl, 100)} | {number(r.ndtw, 100)} | "
                f"{r.steps} | {r.total_tokens} | {cost} | {error} |"
            )
        return lines

    def markdown(self) -> str:
        """The report as Markdown: errors first, the metrics (SR, SPL, nDTW, SDTW, OSR x100;
        NE, TL in metres), latency, tokens and cost, the settings and one row per episode."""
        lines = [*self.header_lines(), "", *self._metrics_table()]
        lines += ["", "| per step | seconds |", "|---|---|"]
        lines += [f"| {stage} | {seconds:.3f} |" for stage, seconds in self.latency_rows()]
        lines += ["", *self.usage_lines()]
        settings = self.recorded_settings()
        lines += ["", "## Settings", "", "```json", json.dumps(settings, indent=2, default=str),
                  "```", "", "## Episodes", "", *self._episodes_table()]  # fmt: skip
        return "\n".join(lines) + "\n"

    def recorded_settings(self) -> dict[str, Any]:
        """The run's settings as the reports print them (the episode ids left out)."""
        return {k: v for k, v in self.settings.items() if k != "episodes"}

    def latency_rows(self) -> list[tuple[str, float]]:
        """Seconds per step: perception, inference and the whole step (the paper's Table I)."""
        lat = self.latency_s
        return [("perception", lat["perception_per_step"]), ("inference", lat["inference_per_step"]),
                ("total", lat["total_per_step"])]  # fmt: skip

    def usage_lines(self) -> list[str]:
        """Steps, tokens, tagging and cost, as sentences."""
        lat = self.latency_s
        lines = [
            f"Steps per episode: {lat['steps_per_episode']:.1f}. Tokens: {self.tokens['total']:.0f} in all, "
            f"{self.tokens['per_episode']:.0f} per episode, "
            f"{self.tokens.get('cached', 0.0):.0f} prompt tokens served from the server's cache.",
            f"Tagging ({self.settings.get('tagger', 'unknown')}): "
            f"{self.tokens.get('tagging_calls', 0.0):.0f} calls, "
            f"{self.tokens.get('tagging', 0.0):.0f} tokens (in the totals above), "
            f"${self.cost_usd.get('tagging') or 0.0:.4f}.",
        ]
        if self.cost_usd.get("total") is not None:
            c = self.cost_usd
            lines.append(
                f"Cost: ${c['total']:.4f} in all (error rows included), ${c['per_episode']:.4f} "
                f"per episode, ${c['per_step']:.5f} per step (list prices of docs/evaluation.md)."
            )
        if self.usage_unknown_steps:
            lines.append(
                f"Usage unknown for {self.usage_unknown_steps} model call(s) (the server reported "
                "none, or the call was abandoned at its deadline): their cost is not in the totals."
            )
        return lines

    def write(self, folder: str | os.PathLike[str], stem: str = "report") -> tuple[Path, Path]:
        """Write ``{stem}.json`` and ``{stem}.md`` into ``folder``; returns both paths."""
        out = Path(folder)
        out.mkdir(parents=True, exist_ok=True)
        json_path, md_path = out / f"{stem}.json", out / f"{stem}.md"
        json_path.write_text(self.model_dump_json(indent=2), encoding="utf-8")
        md_path.write_text(self.markdown(), encoding="utf-8")
        return json_path, md_path
