"""An evaluation looked at again without calling a model: rescored under another rule from its
rows, or replayed from its traces (``docs/evaluation.md``, "Every reply kept")."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ..agent import AgentConfig
from ..episode import Episode
from ..errors import DatasetError
from ..navigator import Navigator
from ..records import read_trace
from ..replay import TraceMLLM, TraceTagger
from ..scheduling import Scheduling
from .costs import Price
from .report import Report
from .results import EpisodeRow, ResultsFile
from .runner import Environment, run_episode, score_episode
from .scoring import Scoring

__all__ = ["TIMED", "comparable", "read_results", "replay_rows", "rescore"]

TIMED = ("perception_s", "inference_s", "step_total_s")
"""The row fields a replay cannot reproduce: seconds measured on this machine."""


def read_results(folder: str | os.PathLike[str]) -> tuple[dict[str, Any], list[EpisodeRow]]:
    """The settings and rows of ``folder/results.jsonl`` (read, validated, never written).

    Raises:
        DatasetError: no results file there, or a bad one.
    """
    path = Path(folder) / "results.jsonl"
    if not path.is_file():
        raise DatasetError(f"{path}: no results file (expected the output folder of an eval)")
    settings, rows = ResultsFile(path).read()
    if settings is None:
        raise DatasetError(f"{path}: no settings line; not a results file of this version")
    return settings, rows


def _by_id(
    episodes: Sequence[Episode], rows: Sequence[EpisodeRow], path: str
) -> dict[str, Episode]:
    wanted = {str(e.episode_id): e for e in episodes}
    missing = sorted({r.episode_id for r in rows} - set(wanted))
    if missing:
        raise DatasetError(f"{path}: rows of episodes the dataset does not have: {missing[:10]}")
    return wanted


def rescore(
    rows: Sequence[EpisodeRow],
    episodes: Sequence[Episode],
    make_environment: Callable[[], Environment],
    scoring: Scoring,
    settings: dict[str, Any] | None = None,
) -> Report:
    """The report of ``rows`` under ``scoring`` (another success rule, DTW mode or distance),
    from the positions they recorded: the environment measures geodesics; no model is asked.
    Error rows stay error rows."""
    by_id = _by_id(episodes, rows, "rows")
    index = {episode_id: i for i, episode_id in enumerate(by_id)}
    out = []
    for row in sorted(rows, key=lambda r: (r.run, index[r.episode_id])):
        if row.error is not None:
            out.append(row)
            continue
        episode = by_id[row.episode_id]
        env = make_environment()
        env.reset(episode)
        scores = score_episode(episode, env, row.positions, row.stop_called, scoring,
                               row.endpoints or None)  # fmt: skip
        out.append(row.model_copy(update={**scores, "distance": scoring.distance}))
    return Report.from_rows(out, scoring, settings={**(settings or {}), **scoring.to_dict()})


class _FromTrace:
    """A navigator answering from one trace: its replies and its tags, its config."""

    def __init__(self, trace_path: Path) -> None:
        self.trace = read_trace(trace_path)

    def __call__(self, env: Any) -> Navigator:
        world = getattr(env, "simulator", None)
        body = env if world is None else world
        header = self.trace.header
        config = AgentConfig.from_dict(header.get("config") or {})
        # the run's scheduling: the header's (format 4), else what an older config carried
        recorded = header.get("scheduling")
        legacy = Scheduling.split_legacy(header.get("config") or {})[1]
        scheduling = Scheduling.from_dict(recorded if isinstance(recorded, dict) else legacy)
        return Navigator(TraceMLLM(self.trace.records), body, body,
                         tagger=TraceTagger(self.trace.records), config=config,
                         scheduling=scheduling)  # fmt: skip


def replay_rows(
    folder: str | os.PathLike[str],
    rows: Sequence[EpisodeRow],
    episodes: Sequence[Episode],
    make_environment: Callable[[], Environment],
    scoring: Scoring,
    prices: Mapping[str, Price] | None = None,
) -> list[tuple[EpisodeRow, EpisodeRow]]:
    """Each scored row with a trace, run again from its trace's replies: ``(recorded,
    replayed)``, its cost at ``prices`` (the run's, ``costs.table_of(settings["prices"])``).
    Error rows are left out (their failed calls cannot be replayed)."""
    by_id = _by_id(episodes, rows, str(folder))
    pairs = []
    for row in rows:
        if row.error is not None or row.trace is None:
            continue
        factory = _FromTrace(Path(folder) / row.trace)
        again = run_episode(by_id[row.episode_id], make_environment, factory, run=row.run,
                            scoring=scoring, prices=prices)  # fmt: skip
        pairs.append((row, again))
    return pairs


def comparable(row: EpisodeRow) -> str:
    """A row's JSON without what a replay cannot reproduce (seconds, the trace's file name)."""
    data = json.loads(row.model_dump_json())
    for name in (*TIMED, "trace"):
        data.pop(name, None)
    return json.dumps(data, sort_keys=True)
