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
import contextlib
import functools
import json
import logging
import math
import os
import traceback
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .. import _checks
from ..coordination import state_for
from ..episode import Episode
from ..errors import CapReachedError, InvalidInputError
from ..navigator import Navigator
from ..protocols import DensePath, Environment, TopDownViewer, Usage, Vec3
from ..ratelimit import RateLimiter
from ..records import EpisodeResult, StepRecord, sum_usage
from ..topdown import EpisodeMap, write_episode_map
from . import metrics
from .costs import Price, cost_usd, price_for
from .outcomes import infrastructure_failure
from .report import Report
from .results import EpisodeRow, ResultsFile, file_stem
from .schedule import Budget, check_picklable, read_ledger, run_jobs
from .scoring import Scoring, score_path

log = logging.getLogger("fastsmartway.eval")

__all__ = [
    "Environment",
    "EpisodeRow",
    "EpisodeWalk",
    "Report",
    "Scoring",
    "evaluate",
    "run_episode",
]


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
    endpoints: Sequence[Sequence[float]] | None = None,
) -> dict[str, float]:
    """The metrics of an episode walked in ``env``, as an :class:`EpisodeRow`'s fields.

    SPL's shortest distance is the environment's own start-goal distance (under geodesic
    scoring the simulator's geodesic, as habitat-lab measures it at reset and Open-Nav reads
    its ``distance[0]``), not the episode file's ``info.geodesic_distance``, which the row
    keeps beside it (``episode_geodesic_m``). Only when the environment finds the goal
    unreachable from the start is the file's value used (docs/evaluation.md).
    """
    measure = measure_of(env, scoring)
    shortest = float(measure(episode.start_position, episode.goal_position))
    if not math.isfinite(shortest) and episode.geodesic_distance is not None:
        shortest = float(episode.geodesic_distance)
    reference = episode.gt_locations or episode.reference_path
    scores = score_path(
        positions, reference, episode.goal_position, stop_called, shortest, measure, scoring,
        endpoints,
    )  # fmt: skip
    fields: dict[str, float] = {name: getattr(scores, name) for name in scores.__slots__}
    if episode.geodesic_distance is not None:
        fields["episode_geodesic_m"] = float(episode.geodesic_distance)
    return fields


def _compact(positions: Sequence[Sequence[float]]) -> list[list[float]]:
    """Positions rounded to the millimetre, for the rows (results files stay small)."""
    return [[round(float(c), 3) for c in p] for p in positions]


def _trace_path(trace_dir: str | None, episode: Episode, run: int) -> Path | None:
    """A fresh trace file for this attempt at the run, named by :func:`file_stem` (an earlier
    attempt's trace is kept; nothing existing is ever overwritten, and the name cannot leave
    ``trace_dir``, whatever the episode id holds)."""
    if trace_dir is None:
        return None
    folder = Path(trace_dir)
    folder.mkdir(parents=True, exist_ok=True)
    stem = file_stem(str(episode.episode_id), run)
    for attempt in range(1, 10_000):
        name = f"{stem}.jsonl" if attempt == 1 else f"{stem}-attempt{attempt}.jsonl"
        path = folder / name
        siblings = (path, path.with_suffix(".map.npz"), path.with_suffix(".html"),
                    path.with_suffix(".images"))  # fmt: skip
        if not any(os.path.lexists(p) for p in siblings):
            return path  # (one run of one id runs at a time: an evaluation's keys are unique)
    raise InvalidInputError(f"{folder}: 10,000 attempts at {stem} already; clean the folder")


class EpisodeWalk:
    """One episode's walk: the positions after each step and the navigator's records, kept
    as they come so that a run that fails half-way still reports what it spent."""

    def __init__(
        self,
        env: Environment,
        navigator: Navigator,
        key: str,
        budget: Budget | None,
        prices: Mapping[str, Price] | None,
        limiter: RateLimiter | None = None,
    ) -> None:
        self.env, self.navigator, self.key = env, navigator, key
        if limiter is not None:  # every model client of the navigator asks the shared limiter
            attach_limiter(navigator, limiter)
        self.budget, self.prices = budget, prices
        self.positions: list[Vec3] = []
        self.endpoints: list[Vec3] = []  # where each step ended (the dense path replaces
        # ``positions`` at the end; these stay)

    def counted_usd(self, record: StepRecord) -> float:
        """What a step counts toward the cap: the dollars of the tokens the server reported,
        plus, for each billed call whose tokens are unknown (no usage block, an abandoned call),
        a ceiling: the dearest step seen so far, or the most that call could cost
        (:func:`call_ceiling_usd`), whichever is more (``docs/evaluation.md``, "A cap that
        holds"). The row's ``cost_usd`` stays the reported tokens' dollars."""
        model = record.model or getattr(self.navigator.mllm, "model", None)
        known = cost_usd(sum_usage([record.usage, record.tagging_usage]), model, self.prices)
        unknown = unknown_calls(record)
        if not unknown:
            return known or 0.0
        mllm = self.navigator.mllm
        most = call_ceiling_usd(record, price_for(model, self.prices),
                                getattr(mllm, "max_tokens", None), getattr(mllm, "detail", None))  # fmt: skip
        dearest = 0.0 if self.budget is None else self.budget.step_usd
        return (known or 0.0) + unknown * max(most, dearest)

    def run(
        self,
        episode: Episode,
        trace: Path | None,
        on_step: Callable[[StepRecord], None] | None = None,
    ) -> EpisodeResult:
        """Step the navigator to the episode's end, asking the budget before each model call;
        ``on_step`` sees each record as it comes (the demo prints it).

        Raises:
            CapReachedError: the next call would pass the spending cap (at a step boundary).
        """
        navigator, env, budget = self.navigator, self.env, self.budget
        about = {"id": episode.episode_id, "scene": episode.scene_id}
        generator = getattr(env, "episode_generator", None)  # the built-in simulator's
        if isinstance(generator, str):
            about["generator"] = generator
        navigator.reset(episode.instruction, trace_path=trace, episode=about)
        self.positions.append(tuple(env.position()))  # type: ignore[arg-type]
        try:
            while not navigator.done:
                if budget is not None and not budget.may_call(self.key):
                    raise CapReachedError(
                        f"the spending cap of ${budget.max_usd:g} would be passed by the next "
                        f"model call (step {len(navigator.records)}); resume with a higher cap"
                    )
                record = navigator.step()
                if on_step is not None:
                    on_step(record)
                if budget is not None:  # the decision's and the tagger's tokens alike
                    budget.spend(self.key, self.counted_usd(record))
                self.positions.append(tuple(env.position()))  # type: ignore[arg-type]
        finally:
            navigator.close()
        self.endpoints = list(self.positions)
        if isinstance(env, DensePath):
            self.positions = [tuple(p) for p in env.path()]  # type: ignore[misc]
        return navigator.result()


def attach_limiter(navigator: Navigator, limiter: RateLimiter) -> None:
    """Give ``limiter`` to the navigator's model clients: its MLLM and its tagger's, each where
    it (or the MLLM it wraps) has ``use_rate_limiter``."""
    for holder in (navigator.mllm, navigator.tagger):
        for client in (holder, getattr(holder, "mllm", None), getattr(holder, "inner", None)):
            use = getattr(client, "use_rate_limiter", None)
            if callable(use):
                use(limiter)


def unknown_calls(record: StepRecord) -> int:
    """The billed model calls of a step whose tokens are unknown: every decision call when the
    step has no usage (its replies, re-asks included, or the one call a failure ended), and the
    tagger's (``tagging_usage_unknown``)."""
    called = len(record.replies) or int((record.failure or "").startswith("mllm"))
    return (called if record.usage is None else 0) + record.tagging_usage_unknown


CEILING_MAX_TOKENS = 4096
"""The reply tokens a call is priced at when the client does not say its ``max_tokens``."""


def call_ceiling_usd(
    record: StepRecord, price: Price | None, max_tokens: int | None, detail: str | None
) -> float:
    """The most one call of this step could cost: every prompt character a token (o200k never
    makes more tokens than the text has UTF-8 bytes, and the prompts are ASCII), the images at
    their most (``detail="low"``: 85 tokens; else 1,445, a 768 x 2048 image at ``high``), 64
    tokens of chat formatting, and ``max_tokens`` of reply, all at the model's price."""
    if price is None:
        return 0.0
    from ..tokens import image_tokens

    per_image = image_tokens(768, 2048, "high") if detail != "low" else image_tokens(1, 1, "low")
    prompt = record.prompt_chars + record.prompt_images * per_image + 64
    reply = max_tokens if isinstance(max_tokens, int) and max_tokens > 0 else CEILING_MAX_TOKENS
    return (prompt * price.input_per_m + reply * price.output_per_m) / 1e6


def _write_map(trace: Path, episode: Episode, env: Environment, walk: EpisodeWalk) -> None:
    """Beside the trace, the episode's map (``<trace stem>.map.npz``): the episode, the path
    taken, and the environment's top-down view when it has one; a view that fails leaves the
    map without it and the map says why (the run's score never depends on its map)."""
    view, why = None, "the environment offers no top-down view"
    if isinstance(env, TopDownViewer):
        try:
            view, why = env.top_down_view(), ""
        except Exception as err:  # recorded in the map, which the episode page shows
            why = f"the top-down view failed: {type(err).__name__}: {err}"
            log.warning("episode %s: %s", episode.episode_id, why)
    episode_map = EpisodeMap.of(episode, walk.positions, view, why, walk.endpoints)
    with trace.with_suffix(".map.npz").open("xb") as target:  # never over an existing file
        write_episode_map(target, episode_map)


def _usage_fields(
    records: Sequence[StepRecord], prices: Mapping[str, Price] | None
) -> dict[str, Any]:
    """Tokens, dollars and per-step seconds of the steps taken (a failed run's too)."""
    steps = max(1, len(records))
    tagging = sum_usage([r.tagging_usage for r in records])
    total = sum_usage([r.usage for r in records] + [r.tagging_usage for r in records])
    usage = total or Usage()
    model = next((r.model for r in records if r.model), None)
    called = [r for r in records if r.replies or (r.failure or "").startswith("mllm")]
    return {
        "steps": len(records),
        "decisions": sum(1 for r in records if r.decision is not None),
        "perception_s": sum(r.timings.perception for r in records) / steps,
        "inference_s": sum(r.timings.inference for r in records) / steps,
        "step_total_s": sum(r.timings.total for r in records) / steps,
        "prompt_tokens": usage.prompt_tokens,
        "completion_tokens": usage.completion_tokens,
        "total_tokens": usage.total_tokens,
        "cached_tokens": usage.cached_tokens,
        # model calls billed whose tokens are unknown: decisions and tagging calls alike
        "usage_unknown_steps": sum(1 for r in called if r.usage is None)
        + sum(r.tagging_usage_unknown for r in records),
        "model": model,
        "cost_usd": cost_usd(total, model, prices),
        "tagging_calls": sum(r.tagging_calls for r in records),
        "tagging_tokens": 0 if tagging is None else tagging.total_tokens,
        "tagging_cost_usd": cost_usd(tagging, model, prices) if tagging is not None else 0.0,
    }


def run_episode(
    episode: Episode,
    make_environment: Callable[[], Environment],
    make_navigator: Callable[[Environment], Navigator],
    *,
    run: int = 0,
    scoring: Scoring | None = None,
    prices: Mapping[str, Price] | None = None,
    budget: Budget | None = None,
    trace_dir: str | None = None,
    limiter: RateLimiter | None = None,
    **rule: Any,
) -> EpisodeRow:
    """Run one episode and measure it.

    An episode the infrastructure ended (``eval.outcomes``: the MLLM's server after its
    retries, the simulator, a missing extra or scene, the cap, any exception) is an error row
    with the error's class and message and the tokens and dollars it spent; only an episode
    that ended by what the agent did is scored. Positions: the environment's dense path when it
    keeps one (a ``path()`` method returning every position it passed through, at most 0.25 m
    apart, as VLN-CE records low-level steps), else its position after each decision.

    Args:
        scoring: the success rule, DTW mode and distance; or give them as
            :meth:`Scoring.make`'s keywords (``distance``, ``success_distance``,
            ``require_stop``, ``inclusive``, ``dtw``, ``protocol``).
        budget, limiter: the evaluation's spending cap and rate limiter (its workers share them).
        trace_dir: write the navigator's trace of this run into this folder (the row names it).
    """
    scoring = Scoring.make(**rule) if scoring is None else scoring
    base: dict[str, Any] = {"episode_id": str(episode.episode_id), "run": run,
                            "scene": episode.scene_id, "distance": scoring.distance}  # fmt: skip
    trace = _trace_path(trace_dir, episode, run)
    if trace is not None:
        base["trace"] = f"{trace.parent.name}/{trace.name}"
    walk: EpisodeWalk | None = None
    try:
        env = make_environment()
        env.reset(episode)
        walk = EpisodeWalk(env, make_navigator(env), f"{episode.episode_id}#{run}", budget, prices,
                           limiter)  # fmt: skip
        base["motion_profile"] = walk.navigator.config.motion_profile
        result = walk.run(episode, trace)
        if trace is not None and trace.is_file():
            _write_map(trace, episode, env, walk)
        base.update(_usage_fields(result.records, prices), done_reason=result.done_reason,
                    positions=_compact(walk.positions),
                    endpoints=_compact(walk.endpoints))  # fmt: skip
        failed = infrastructure_failure(result)
        if failed is not None:
            return EpisodeRow(**base, error=f"{failed[0]}: {failed[1]}", error_type=failed[0])
        scores = score_episode(episode, env, walk.positions, result.stop_called, scoring,
                               walk.endpoints)  # fmt: skip
        return EpisodeRow(**base, **scores, stop_called=result.stop_called)
    except Exception as err:  # one failing episode never stops the others; recorded in its row
        summary = "".join(traceback.format_exception_only(type(err), err)).strip()
        records = [] if walk is None else walk.navigator.records
        base.update(_usage_fields(records, prices))
        base["positions"] = [] if walk is None else _compact(walk.positions)
        return EpisodeRow(**base, error=summary, error_type=type(err).__name__)


def _budget(
    max_cost_usd: float | None,
    old: list[EpisodeRow],
    pool: concurrent.futures.Executor,
    results: ResultsFile | None,
) -> Budget:
    """The cap's budget: what the results file spent already counts: its spend ledger's total
    (every step of every invocation, a killed one's too), or, for a file written before the
    ledger, its rows' costs (errored attempts too), which then start the ledger. The dearest
    step is the first estimate of a call. Shared by every worker of ``pool``."""
    rows_spent = sum(r.cost_usd or 0.0 for r in old)
    step = max(((r.cost_usd or 0.0) / max(1, r.steps) for r in old), default=0.0)
    ledger = None
    spent = rows_spent
    if results is not None:
        ledger = results.path.with_name(results.path.name + ".spend")
        if results.created and ledger.exists():
            ledger.unlink()  # a new results file: an old ledger beside it is not its spend
        if ledger.exists():
            spent, dearest = read_ledger(ledger)
            spent, step = max(spent, rows_spent), max(step, dearest)
        elif rows_spent > 0:  # a file from before the ledger: its rows start it
            ledger.write_text(json.dumps({"key": "(rows)", "usd": rows_spent}) + "\n",
                              encoding="utf-8")  # fmt: skip
    state = state_for(pool, {}) if max_cost_usd is not None or ledger is not None else None
    return Budget(max_cost_usd, spent, step_usd=step, state=state, ledger=ledger)


@contextlib.contextmanager
def _shared(
    max_cost_usd: float | None,
    old: list[EpisodeRow],
    pool: concurrent.futures.Executor,
    results: ResultsFile | None,
    tpm: int | None,
    rpm: int | None,
) -> Iterator[tuple[Budget, RateLimiter]]:
    """What every worker of the evaluation shares, the cap's budget and the rate limiter, in
    the state ``pool``'s workers reach (``coordination.state_for``); closed on every exit."""
    made: list[Budget | RateLimiter] = []
    try:
        budget = _budget(max_cost_usd, old, pool, results)
        made.append(budget)
        limiter = RateLimiter(tpm, rpm, state=state_for(pool, {}))
        made.append(limiter)
        yield budget, limiter
    finally:
        for shared in made:
            shared.close()


def _checked(
    episodes: Iterable[Episode],
    runs: int,
    max_cost_usd: float | None,
    settings: dict[str, Any],
    prices: Mapping[str, Price] | None = None,
    rates: tuple[int | None, int | None] = (None, None),
) -> list[Episode]:
    model = settings.get("model")
    if max_cost_usd is not None and isinstance(model, str) and price_for(model, prices) is None:
        raise InvalidInputError(
            f"max_cost_usd: the model {model!r} (settings) has no price, so the cap could not "
            "hold; pass prices= with its price"
        )
    todo = list(episodes)
    if not todo:
        raise InvalidInputError("episodes: expected at least one episode, got none")
    _checks.positive_int("runs", runs)
    if max_cost_usd is not None:
        _checks.non_negative("max_cost_usd", max_cost_usd, "USD")
    for name, rate in zip(("tpm", "rpm"), rates, strict=True):  # before any file is written
        if rate is not None:
            _checks.integer(name, rate, 1)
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

    warned: bool = False

    def __call__(self, row: EpisodeRow) -> None:
        if row.motion_profile == "safe" and not self.warned:  # what the navigator ran under
            self.warned = True
            log.warning("this evaluation runs under the safe motion profile: clamped motion is not "
                        "the paper's (motion_profile='paper' reproduces it; docs/evaluation.md)")  # fmt: skip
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

    def todo(
        self, old: list[EpisodeRow]
    ) -> tuple[dict[tuple[str, int], EpisodeRow], list[tuple[Episode, int]], set[tuple[str, int]]]:
        """The rows resumed from ``old``, the runs left to do, and those retried after an error."""
        rows = self.resumed(old)
        jobs = [(e, r) for e, r in self.runs if (str(e.episode_id), r) not in rows]
        retried = {r.key for r in old if r.error is not None and r.key in self.order} - set(rows)
        return rows, jobs, retried

    def resumed(self, old: list[EpisodeRow]) -> dict[tuple[str, int], EpisodeRow]:
        """The rows of a results file that count as done for this plan."""
        return {r.key: r for r in old if r.error is None and r.key in self.order}

    def report(self, rows: dict[tuple[str, int], EpisodeRow], scoring: Scoring,
               stopped: str | None, **how: Any) -> Report:  # fmt: skip
        ordered = sorted((r for r in rows.values() if r.key in self.order),
                         key=lambda r: self.order[r.key])  # fmt: skip
        return Report.from_rows(ordered, scoring, settings=self.settings, stopped=stopped, **how)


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
    trace_dir: str | os.PathLike[str] | None = None,
    errors_as_failures: bool = False,
    tpm: int | None = None,
    rpm: int | None = None,
    **rule: Any,
) -> Report:
    """Run ``episodes`` (``runs`` times each) and report their metrics.

    Args:
        episodes: the episodes (``load_r2r_ce(...)`` or the simulator's).
        make_environment: builds a fresh :class:`Environment` for each episode run, in the
            worker; ``make_navigator`` its :class:`Navigator` (picklable for a process pool).
        executor: any ``concurrent.futures.Executor`` (Dask's ``Client.get_executor()``, a
            ``ProcessPoolExecutor``, ...); a thread pool of ``workers`` threads when None.
        runs: repeated runs of every episode (the paper: four); ``progress``: a tqdm bar.
        results_path: a JSONL file that receives each row as it finishes, after a line
            recording the settings; when it exists and its settings equal this run's, rows
            without an error are kept and their runs skipped (resume).
        scoring: the success rule, DTW mode and distance in one object; or give them as
            :meth:`Scoring.make`'s keywords (``protocol``, ``success_distance``,
            ``require_stop``, ``inclusive``, ``dtw``, ``distance``; VLN-CE's by default).
        settings: what else defines the run (MLLM, model, config, seeds), JSON-ready; recorded
            and compared on resume (``fresh``: start the file over instead).
        prices: the price table for costs (``costs.PRICES`` by default).
        max_cost_usd: the spending cap, reserved before it is spent and checked before each
            model call (``docs/evaluation.md``, "A cap that holds").
        trace_dir: one navigator trace per episode run goes here (each row names its trace).
        errors_as_failures: the headline counts error rows as failures (the report has both).
        tpm, rpm: tokens and requests per minute all workers stay under (the one shared
            :class:`~fastsmartway.ratelimit.RateLimiter` follows the rate-limit headers too).

    An episode the infrastructure ended (``eval.outcomes``) or whose worker died is an error
    row: never scored, run again on resume.

    Raises:
        InvalidInputError: bad arguments (no episodes, runs < 1, an unknown rule, a factory a
            process pool cannot pickle).
        DatasetError: the results file has other settings, a bad row, or is in use.
    """
    todo = _checked(episodes, runs, max_cost_usd, settings or {}, prices, rates=(tpm, rpm))
    scoring = Scoring.make(**rule) if scoring is None else scoring
    plan = _Plan.make(todo, runs, scoring, settings)
    results = None if results_path is None else ResultsFile(results_path)
    old = [] if results is None else results.open(plan.settings, fresh=fresh)
    rows, jobs, retried = plan.todo(old)
    pool = executor or concurrent.futures.ThreadPoolExecutor(max_workers=workers)
    record = _Recorder(
        rows, results, _progress(len(jobs) + len(rows), len(rows)) if progress else None
    )
    try:
        with _shared(max_cost_usd, old, pool, results, tpm, rpm) as (budget, limiter):
            job = functools.partial(
                run_episode, make_environment=make_environment, make_navigator=make_navigator,
                scoring=scoring, prices=prices, limiter=limiter,
                trace_dir=None if trace_dir is None else os.fspath(trace_dir),
            )  # fmt: skip
            check_picklable(pool, make_environment=make_environment, make_navigator=make_navigator)
            known = [r for r in old if r.key in plan.order]
            stopped = run_jobs(jobs, job, pool, record, budget, scoring.distance, workers, known)
    finally:
        record.close()
        if executor is None:
            pool.shutdown(wait=True)
    counts = {"resumed": len(plan.resumed(old)), "retried": len(retried)}
    return plan.report(rows, scoring, stopped, errors_as_failures=errors_as_failures, **counts)
