"""Evaluation: run episodes concurrently through any ``concurrent.futures.Executor`` and report
VLN-CE's metrics as the paper's Table II prints them.

``evaluate(episodes, make_environment, make_navigator)`` runs every episode
(``runs`` times), streams one JSON row per finished episode to a results file
(:mod:`~fastsmartway.eval.results`, so an interrupted run resumes where it stopped),
schedules the runs (:mod:`~fastsmartway.eval.schedule`) and returns a
:class:`~fastsmartway.eval.report.Report`.
"""

from __future__ import annotations

import concurrent.futures
import functools
import json
import math
import os
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from .. import _checks
from ..episode import Episode
from ..errors import InvalidInputError
from ..navigator import Navigator
from ..protocols import Robot, Sensor, Usage
from ..records import EpisodeResult
from . import metrics
from .costs import Price, cost_usd
from .report import Report
from .results import EpisodeRow, ResultsFile
from .schedule import Cap, check_picklable, run_jobs
from .scoring import Scoring, score_path

__all__ = ["Environment", "EpisodeRow", "Report", "Scoring", "evaluate", "run_episode"]

Vec3 = tuple[float, float, float]


@runtime_checkable
class Environment(Protocol):
    """One episode at a time: a simulator, or a real building with a position tracker.

    ``reset(episode)`` places the agent at the episode's start; ``sensor`` and
    ``robot`` are what the navigator drives; ``position()`` is the agent's
    position in the episode's coordinates (habitat coordinates for R2R-CE),
    read after every step; ``geodesic_distance(a, b)`` is the shortest
    walkable distance between two positions (metres).
    """

    @property
    def sensor(self) -> Sensor: ...

    @property
    def robot(self) -> Robot: ...

    def reset(self, episode: Episode) -> None: ...

    def position(self) -> Vec3: ...

    def geodesic_distance(self, a: Vec3, b: Vec3) -> float: ...


def measure_of(env: Environment, scoring: Scoring) -> Callable[[Any, Any], float]:
    """The distance the scoring asks for: the environment's geodesic, or euclidean."""
    if scoring.distance == "euclidean":
        return metrics.euclidean_distance
    return lambda a, b: float(env.geodesic_distance(tuple(a), tuple(b)))


def score_episode(
    episode: Episode,
    env: Environment,
    positions: Sequence[Sequence[float]],
    stop_called: bool,
    scoring: Scoring,
) -> dict[str, float]:
    """The metrics of an episode walked in ``env``, as an :class:`EpisodeRow`'s fields.

    SPL's shortest distance is the episode's geodesic when the scoring is geodesic and the
    episode has one, else the measured start-goal distance.
    """
    measure = measure_of(env, scoring)
    if scoring.distance == "geodesic" and episode.geodesic_distance is not None:
        shortest = episode.geodesic_distance
    else:
        shortest = float(measure(episode.start_position, episode.goal_position))
    reference = episode.gt_locations or episode.reference_path
    scores = score_path(
        positions, reference, episode.goal_position, stop_called, shortest, measure, scoring
    )
    return {name: getattr(scores, name) for name in scores.__slots__}


def _compact(positions: Sequence[Sequence[float]]) -> list[list[float]]:
    """Positions rounded to the millimetre, for the rows (results files stay small)."""
    return [[round(float(c), 3) for c in p] for p in positions]


def _walk(
    episode: Episode,
    env: Environment,
    navigator: Navigator,
    positions: list[Vec3],
) -> EpisodeResult:
    """Step the navigator to the episode's end, recording the position after each step."""
    navigator.reset(episode.instruction)
    positions.append(tuple(env.position()))  # type: ignore[arg-type]
    while not navigator.done:
        navigator.step()
        positions.append(tuple(env.position()))  # type: ignore[arg-type]
    result = navigator.result()
    navigator.close()
    dense = getattr(env, "path", None)
    if callable(dense):
        positions[:] = [tuple(p) for p in dense()]
    return result


def _usage_fields(result: EpisodeResult, prices: Mapping[str, Price] | None) -> dict[str, Any]:
    steps = max(1, len(result.records))
    usage = result.usage or Usage()
    model = next((r.model for r in result.records if r.model), None)
    return {
        "stop_called": result.stop_called,
        "done_reason": result.done_reason,
        "steps": len(result.records),
        "decisions": result.decisions,
        "perception_s": sum(r.timings.perception for r in result.records) / steps,
        "inference_s": sum(r.timings.inference for r in result.records) / steps,
        "step_total_s": sum(r.timings.total for r in result.records) / steps,
        "prompt_tokens": usage.prompt_tokens,
        "completion_tokens": usage.completion_tokens,
        "total_tokens": usage.total_tokens,
        "cached_tokens": usage.cached_tokens,
        "model": model,
        "cost_usd": cost_usd(result.usage, model, prices),
    }


def run_episode(
    episode: Episode,
    make_environment: Callable[[], Environment],
    make_navigator: Callable[[Environment], Navigator],
    *,
    run: int = 0,
    scoring: Scoring | None = None,
    prices: Mapping[str, Price] | None = None,
    **rule: Any,
) -> EpisodeRow:
    """Run one episode and measure it. Any exception becomes the row's ``error``.

    Positions: the environment's dense path when it keeps one (a ``path()``
    method returning every position it passed through, at most 0.25 m
    apart, as VLN-CE records low-level steps), else its position after each
    decision. TL, nDTW, SDTW and OSR are computed on them.

    Args:
        scoring: the success rule, DTW mode and distance; or give them as
            :meth:`Scoring.make`'s keywords (``distance``, ``success_distance``,
            ``require_stop``, ``inclusive``, ``dtw``, ``protocol``).
    """
    scoring = Scoring.make(**rule) if scoring is None else scoring
    base = {
        "episode_id": str(episode.episode_id),
        "run": run,
        "scene": episode.scene_id,
        "distance": scoring.distance,
    }
    positions: list[Vec3] = []
    try:
        env = make_environment()
        env.reset(episode)
        result = _walk(episode, env, make_navigator(env), positions)
        scores = score_episode(episode, env, positions, result.stop_called, scoring)
        return EpisodeRow(
            **base, **scores, **_usage_fields(result, prices), positions=_compact(positions)
        )
    except Exception as err:  # one failing episode never stops the others; recorded in its row
        summary = "".join(traceback.format_exception_only(type(err), err)).strip()
        return EpisodeRow(**base, error=summary, positions=_compact(positions))


def _checked(episodes: Iterable[Episode], runs: int, max_cost_usd: float | None) -> list[Episode]:
    todo = list(episodes)
    if not todo:
        raise InvalidInputError("episodes: expected at least one episode, got none")
    _checks.positive_int("runs", runs)
    if max_cost_usd is not None:
        _checks.non_negative("max_cost_usd", max_cost_usd, "USD")
    return todo


def _progress(total: int, done: int) -> Callable[[dict[tuple[str, int], EpisodeRow]], None]:
    """A tqdm bar over the runs, showing the running SR; updated with all rows so far."""
    from tqdm import tqdm

    bar = tqdm(total=total, initial=done, unit="episode", desc="evaluate")

    def update(rows: dict[tuple[str, int], EpisodeRow]) -> None:
        finished = [r.success for r in rows.values() if r.success is not None]
        sr = 100.0 * sum(finished) / len(finished) if finished else math.nan
        bar.set_postfix(SR=f"{sr:.1f}", errors=sum(1 for r in rows.values() if r.error))
        bar.update(1)

    update.close = bar.close  # type: ignore[attr-defined]
    return update


@dataclass
class _Recorder:
    """Takes each finished row: into the rows, the results file and the progress bar."""

    rows: dict[tuple[str, int], EpisodeRow]
    results: ResultsFile | None
    bar: Callable[[dict[tuple[str, int], EpisodeRow]], None] | None

    def __call__(self, row: EpisodeRow) -> None:
        self.rows[row.key] = row
        if self.results is not None:
            self.results.append(row)
        if self.bar is not None:
            self.bar(self.rows)

    def close(self) -> None:
        for close in (getattr(self.bar, "close", None), getattr(self.results, "close", None)):
            if close is not None:
                close()


@dataclass(frozen=True)
class _Plan:
    """What an evaluation runs: the settings it records, and the runs in report order."""

    settings: dict[str, Any]
    order: dict[tuple[str, int], int]
    runs: list[tuple[Episode, int]]

    @classmethod
    def make(
        cls, todo: list[Episode], runs: int, scoring: Scoring, settings: dict[str, Any] | None
    ) -> _Plan:
        recorded = {
            **(settings or {}), **scoring.to_dict(),
            "episodes": sorted({str(e.episode_id) for e in todo}), "runs": runs,
        }  # fmt: skip
        recorded = json.loads(json.dumps(recorded, default=str))  # as it will read back
        planned = [(e, r) for r in range(runs) for e in todo]
        order = {(str(e.episode_id), r): i for i, (e, r) in enumerate(planned)}
        return cls(recorded, order, planned)

    def resumed(self, old: list[EpisodeRow]) -> dict[tuple[str, int], EpisodeRow]:
        """The rows of a results file that count as done for this plan."""
        return {r.key: r for r in old if r.error is None and r.key in self.order}

    def report(self, rows: dict[tuple[str, int], EpisodeRow], scoring: Scoring,
               stopped: str | None) -> Report:  # fmt: skip
        ordered = sorted((r for r in rows.values() if r.key in self.order),
                         key=lambda r: self.order[r.key])  # fmt: skip
        return Report.from_rows(ordered, scoring, settings=self.settings, stopped=stopped)


def evaluate(
    episodes: Iterable[Episode],
    make_environment: Callable[[], Environment],
    make_navigator: Callable[[Environment], Navigator],
    executor: concurrent.futures.Executor | None = None,
    *,
    runs: int = 1,
    workers: int = 4,
    results_path: str | os.PathLike[str] | None = None,
    scoring: Scoring | None = None,
    progress: bool = True,
    settings: dict[str, Any] | None = None,
    fresh: bool = False,
    prices: Mapping[str, Price] | None = None,
    max_cost_usd: float | None = None,
    **rule: Any,
) -> Report:
    """Run ``episodes`` (``runs`` times each) and report their metrics.

    Args:
        episodes: the episodes (``load_r2r_ce(...)`` or the simulator's).
        make_environment: builds a fresh :class:`Environment` (called once per
            episode run, in the worker). Must be picklable for a process pool.
        make_navigator: builds the :class:`Navigator` for an environment.
        executor: any ``concurrent.futures.Executor`` (Dask's ``Client.get_executor()``, a
            ``ProcessPoolExecutor``, ...); a thread pool of ``workers`` threads when None.
        runs: repeated runs of every episode (the paper: four).
        results_path: a JSONL file that receives each row as it finishes, after a line
            recording the settings; when it exists and its settings equal this run's, rows
            without an error are kept and their runs skipped (resume).
        scoring: the success rule, DTW mode and distance in one object; or give them as
            :meth:`Scoring.make`'s keywords (``protocol``, ``success_distance``,
            ``require_stop``, ``inclusive``, ``dtw``, ``distance``; VLN-CE's by default).
        settings: what else defines the run (MLLM, model, agent config, seeds, ...),
            JSON-ready; recorded in the results file and compared on resume.
        fresh: start the results file over instead of resuming.
        prices: the price table for costs (``costs.PRICES`` by default).
        max_cost_usd: stop launching episodes once the finished ones cost this much.
        progress: show a tqdm progress bar with the running SR.

    A worker process that dies (out of memory, a crash in native code) makes its episode an
    error row; the other episodes go on in a fresh pool.

    Raises:
        InvalidInputError: bad arguments (no episodes, runs < 1, an unknown protocol, DTW
            mode or distance, a factory a process pool cannot pickle).
        DatasetError: the results file was written with other settings (pass
            ``fresh=True``), or is damaged before its last line.
    """
    todo = _checked(episodes, runs, max_cost_usd)
    scoring = Scoring.make(**rule) if scoring is None else scoring
    plan = _Plan.make(todo, runs, scoring, settings)
    results = None if results_path is None else ResultsFile(results_path)
    rows = plan.resumed([] if results is None else results.open(plan.settings, fresh=fresh))
    jobs = [(e, r) for e, r in plan.runs if (str(e.episode_id), r) not in rows]
    own = executor is None
    pool = concurrent.futures.ThreadPoolExecutor(max_workers=workers) if own else executor
    assert pool is not None
    record = _Recorder(
        rows, results, _progress(len(jobs) + len(rows), len(rows)) if progress else None
    )
    # one episode run with this evaluation's settings (a partial of a module-level function
    # pickles, so process pools and Dask take it)
    job = functools.partial(run_episode, make_environment=make_environment,
                            make_navigator=make_navigator, scoring=scoring, prices=prices)  # fmt: skip
    try:
        check_picklable(pool, make_environment=make_environment, make_navigator=make_navigator)
        cap = Cap(max_cost_usd, sum(r.cost_usd or 0.0 for r in rows.values()))
        stopped = run_jobs(jobs, job, pool, record, cap, scoring.distance)
    finally:
        record.close()
        if own:
            pool.shutdown(wait=True)
    return plan.report(rows, scoring, stopped)
