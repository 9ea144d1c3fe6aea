"""The report of an evaluation: per-episode rows aggregated as the paper's Table II prints
them, with latency, tokens and cost; written as JSON and Markdown."""

from __future__ import annotations

import os
import statistics
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from .results import EpisodeRow
from .scoring import DistanceKind, Scoring

__all__ = ["METRES", "PERCENT", "Report"]

PERCENT = ("success", "spl", "ndtw", "sdtw", "oracle_success")
METRES = ("navigation_error", "path_length")
_LABELS = {
    "success": "SR", "spl": "SPL", "ndtw": "nDTW", "sdtw": "SDTW", "oracle_success": "OSR",
    "navigation_error": "NE (m)", "path_length": "TL (m)",
}  # fmt: skip


def _aggregate(ok: Sequence[EpisodeRow], runs: list[int]) -> dict[str, dict[str, float]]:
    """Per metric: the mean over runs of each run's mean, and the sample std across runs."""
    aggregate: dict[str, dict[str, float]] = {}
    for name in PERCENT + METRES:
        per_run = []
        for run in runs:
            values = [getattr(r, name) for r in ok if r.run == run]
            if values:
                per_run.append(statistics.fmean(values))
        if per_run:
            std = statistics.stdev(per_run) if len(per_run) > 1 else 0.0
            aggregate[name] = {"mean": statistics.fmean(per_run), "std": std}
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
    }


def _cost(rows: Sequence[EpisodeRow]) -> dict[str, float | None]:
    priced = [r.cost_usd for r in rows if r.cost_usd is not None]
    total_steps = sum(r.steps for r in rows)
    return {
        "total": sum(priced) if priced else None,
        "per_episode": sum(priced) / len(priced) if priced else None,
        "per_step": sum(priced) / total_steps if priced and total_steps else None,
        "unpriced_rows": float(sum(1 for r in rows if r.cost_usd is None and r.total_tokens)),
    }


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
    aggregate: dict[str, dict[str, float]]
    latency_s: dict[str, float]
    tokens: dict[str, float]
    cost_usd: dict[str, float | None] = Field(default_factory=dict)
    settings: dict[str, Any] = Field(default_factory=dict)
    stopped: str | None = None

    @classmethod
    def from_rows(
        cls,
        rows: Sequence[EpisodeRow],
        scoring: Scoring,
        *,
        settings: dict[str, Any] | None = None,
        stopped: str | None = None,
    ) -> Report:
        """Aggregate ``rows`` (error rows are counted, never averaged) scored by ``scoring``."""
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
            latency_s=_latency(ok),
            tokens=_tokens(ok),
        )

    def _header(self) -> list[str]:
        rule = f"NE {self.comparison} {self.success_distance:g} m" + (
            " and stop called" if self.require_stop else " (stop not required)"
        )
        profile = (self.settings.get("config") or {}).get("motion_profile")
        lines = [
            f"Episodes: {self.episodes} x {self.runs} run(s); finished {self.finished}, errors {self.errors}. "
            f"Distance to goal: {self.distance}; success ({self.protocol or 'custom'}): {rule}; "
            f"DTW: {self.dtw}" + (f"; motion profile: {profile}" if profile else "") + ".",
        ]
        if self.stopped:
            lines.append(f"Stopped early: {self.stopped}.")
        return lines

    def markdown(self) -> str:
        """The aggregate as a Markdown table (SR, SPL, nDTW, SDTW, OSR x100; NE, TL in metres)."""
        lines = [
            *self._header(),
            "",
            "| metric | " + ("mean ± std" if self.runs > 1 else "value") + " |",
            "|---|---|",
        ]
        for name, label in _LABELS.items():
            if name not in self.aggregate:
                continue
            scale = 100.0 if name in PERCENT else 1.0
            mean, std = self.aggregate[name]["mean"] * scale, self.aggregate[name]["std"] * scale
            value = f"{mean:.2f} ± {std:.2f}" if self.runs > 1 else f"{mean:.2f}"
            lines.append(f"| {label} | {value} |")
        lat = self.latency_s
        lines += [
            "",
            "| per step | seconds |",
            "|---|---|",
            f"| perception | {lat['perception_per_step']:.3f} |",
            f"| inference | {lat['inference_per_step']:.3f} |",
            f"| total | {lat['total_per_step']:.3f} |",
            "",
            f"Steps per episode: {lat['steps_per_episode']:.1f}. Tokens: {self.tokens['total']:.0f} in all, "
            f"{self.tokens['per_episode']:.0f} per episode, "
            f"{self.tokens.get('cached', 0.0):.0f} prompt tokens served from the server's cache.",
        ]
        if self.cost_usd.get("total") is not None:
            c = self.cost_usd
            lines.append(
                f"Cost: ${c['total']:.4f} in all, ${c['per_episode']:.4f} per episode, "
                f"${c['per_step']:.5f} per step (list prices of docs/evaluation.md)."
            )
        return "\n".join(lines) + "\n"

    def write(self, folder: str | os.PathLike[str], stem: str = "report") -> tuple[Path, Path]:
        """Write ``{stem}.json`` and ``{stem}.md`` into ``folder``; returns both paths."""
        out = Path(folder)
        out.mkdir(parents=True, exist_ok=True)
        json_path, md_path = out / f"{stem}.json", out / f"{stem}.md"
        json_path.write_text(self.model_dump_json(indent=2), encoding="utf-8")
        md_path.write_text(self.markdown(), encoding="utf-8")
        return json_path, md_path
