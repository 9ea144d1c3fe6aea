"""Evaluation: run episodes concurrently through any ``concurrent.futures.Executor`` and report
VLN-CE's metrics as the paper's Table II prints them.

``evaluate(episodes, make_environment, make_navigator)`` runs every episode
(``runs`` times), streams one JSON row per finished episode to a results file
(so an interrupted run resumes where it stopped), and returns a
:class:`Report` with per-episode rows, the aggregate (mean, and standard
deviation across runs), the per-step latency breakdown and token usage.
"""

from __future__ import annotations

import concurrent.futures
import functools
import json
import math
import os
import pickle
import statistics
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, Protocol, runtime_checkable

from pydantic import BaseModel, ConfigDict, Field

from .. import _checks
from ..episode import Episode
from ..errors import DatasetError, InvalidInputError
from ..navigator import Navigator
from ..protocols import Robot, Sensor, Usage
from . import metrics
from .costs import Price, cost_usd

__all__ = ["Environment", "EpisodeRow", "Report", "evaluate", "run_episode"]

Vec3 = tuple[float, float, float]
DistanceKind = Literal["geodesic", "euclidean"]
PERCENT = ("success", "spl", "ndtw", "sdtw", "oracle_success")
METRES = ("navigation_error", "path_length")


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


class EpisodeRow(BaseModel):
    """One run of one episode: its metrics, or the error that stopped it."""

    model_config = ConfigDict(frozen=True)

    episode_id: str
    run: int = 0
    scene: str = ""
    error: str | None = None
    success: float | None = None
    spl: float | None = None
    ndtw: float | None = None
    sdtw: float | None = None
    oracle_success: float | None = None
    navigation_error: float | None = None
    path_length: float | None = None
    start_goal_distance: float | None = None
    stop_called: bool = False
    done_reason: str | None = None
    steps: int = 0
    decisions: int = 0
    perception_s: float = 0.0
    inference_s: float = 0.0
    step_total_s: float = 0.0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    total_tokens: int = 0
    cached_tokens: int = 0
    model: str | None = None
    cost_usd: float | None = None
    distance: DistanceKind = "geodesic"
    positions: list[list[float]] = Field(default_factory=list)

    @property
    def key(self) -> tuple[str, int]:
        return (self.episode_id, self.run)


def _distance(env: Environment, kind: DistanceKind) -> Callable[[Any, Any], float]:
    if kind == "euclidean":
        return metrics.euclidean_distance
    return lambda a, b: float(env.geodesic_distance(tuple(a), tuple(b)))


def _compact(positions: Sequence[Sequence[float]]) -> list[list[float]]:
    """Positions rounded to the millimetre, for the rows (results files stay small)."""
    return [[round(float(c), 3) for c in p] for p in positions]


def run_episode(
    episode: Episode,
    make_environment: Callable[[], Environment],
    make_navigator: Callable[[Environment], Navigator],
    *,
    run: int = 0,
    distance: DistanceKind = "geodesic",
    success_distance: float = metrics.SUCCESS_DISTANCE_M,
    require_stop: bool = True,
    inclusive: bool = False,
    dtw: str = "exact",
    prices: Mapping[str, Price] | None = None,
) -> EpisodeRow:
    """Run one episode and measure it. Any exception becomes the row's ``error``.

    Positions: the environment's dense path when it keeps one (a ``path()``
    method returning every position it passed through, at most 0.25 m
    apart, as VLN-CE records low-level steps), else its position after each
    decision. TL, nDTW, SDTW and OSR are computed on them.
    """
    base = {
        "episode_id": str(episode.episode_id),
        "run": run,
        "scene": episode.scene_id,
        "distance": distance,
    }
    positions: list[Vec3] = []
    try:
        env = make_environment()
        env.reset(episode)
        navigator = make_navigator(env)
        navigator.reset(episode.instruction)
        positions.append(tuple(env.position()))  # type: ignore[arg-type]
        while not navigator.done:
            navigator.step()
            positions.append(tuple(env.position()))  # type: ignore[arg-type]
        result = navigator.result()
        navigator.close()
        dense = getattr(env, "path", None)
        if callable(dense):
            positions = [tuple(p) for p in dense()]
        measure = _distance(env, distance)
        goal = episode.goal_position
        ne = metrics.navigation_error(positions[-1], goal, measure)
        sr = metrics.success(
            ne,
            result.stop_called,
            success_distance=success_distance,
            require_stop=require_stop,
            inclusive=inclusive,
        )
        tl = metrics.path_length(positions)
        if distance == "geodesic" and episode.geodesic_distance is not None:
            d0 = episode.geodesic_distance
        else:
            d0 = float(measure(episode.start_position, goal))
        reference = episode.gt_locations or episode.reference_path
        ndtw = metrics.ndtw(positions, reference, success_distance=success_distance, mode=dtw)
        steps = max(1, len(result.records))
        usage = result.usage or Usage()
        model = next((r.model for r in result.records if r.model), None)
        return EpisodeRow(
            **base,
            success=sr,
            spl=metrics.spl(sr, d0, tl),
            ndtw=ndtw,
            sdtw=metrics.sdtw(sr, ndtw),
            oracle_success=metrics.oracle_success(
                positions, goal, measure, success_distance=success_distance, inclusive=inclusive
            ),
            navigation_error=ne,
            path_length=tl,
            start_goal_distance=d0,
            stop_called=result.stop_called,
            done_reason=result.done_reason,
            steps=len(result.records),
            decisions=result.decisions,
            perception_s=sum(r.timings.perception for r in result.records) / steps,
            inference_s=sum(r.timings.inference for r in result.records) / steps,
            step_total_s=sum(r.timings.total for r in result.records) / steps,
            prompt_tokens=usage.prompt_tokens,
            completion_tokens=usage.completion_tokens,
            total_tokens=usage.total_tokens,
            cached_tokens=usage.cached_tokens,
            model=model,
            cost_usd=cost_usd(result.usage, model, prices),
            positions=_compact(positions),
        )
    except Exception as err:  # one failing episode never stops the others; recorded in its row
        summary = "".join(traceback.format_exception_only(type(err), err)).strip()
        return EpisodeRow(**base, error=summary, positions=_compact(positions))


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
        *,
        distance: DistanceKind,
        success_distance: float,
        require_stop: bool,
        inclusive: bool = False,
        protocol: str | None = None,
        dtw: str = "exact",
        settings: dict[str, Any] | None = None,
        stopped: str | None = None,
    ) -> Report:
        ok = [r for r in rows if r.error is None]
        runs = sorted({r.run for r in rows}) or [0]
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
        steps = sum(r.steps for r in ok)

        def per_step(field: str) -> float:
            return sum(getattr(r, field) * r.steps for r in ok) / steps if steps else 0.0

        latency = {
            "perception_per_step": per_step("perception_s"),
            "inference_per_step": per_step("inference_s"),
            "total_per_step": per_step("step_total_s"),
            "steps_per_episode": steps / len(ok) if ok else 0.0,
        }
        tokens = {
            "prompt": float(sum(r.prompt_tokens for r in ok)),
            "completion": float(sum(r.completion_tokens for r in ok)),
            "total": float(sum(r.total_tokens for r in ok)),
            "cached": float(sum(r.cached_tokens for r in ok)),
            "per_episode": sum(r.total_tokens for r in ok) / len(ok) if ok else 0.0,
        }
        priced = [r.cost_usd for r in rows if r.cost_usd is not None]
        total_steps = sum(r.steps for r in rows)
        cost: dict[str, float | None] = {
            "total": sum(priced) if priced else None,
            "per_episode": sum(priced) / len(priced) if priced else None,
            "per_step": sum(priced) / total_steps if priced and total_steps else None,
            "unpriced_rows": float(sum(1 for r in rows if r.cost_usd is None and r.total_tokens)),
        }
        return cls(
            rows=list(rows),
            protocol=protocol,
            dtw=dtw,
            cost_usd=cost,
            settings=dict(settings or {}),
            stopped=stopped,
            runs=len(runs),
            episodes=len({r.episode_id for r in rows}),
            finished=len(ok),
            errors=len(rows) - len(ok),
            distance=distance,
            success_distance=success_distance,
            require_stop=require_stop,
            comparison="<=" if inclusive else "<",
            aggregate=aggregate,
            latency_s=latency,
            tokens=tokens,
        )

    def markdown(self) -> str:
        """The aggregate as a Markdown table (SR, SPL, nDTW, SDTW, OSR x100; NE, TL in metres)."""
        labels = {
            "success": "SR", "spl": "SPL", "ndtw": "nDTW", "sdtw": "SDTW", "oracle_success": "OSR",
            "navigation_error": "NE (m)", "path_length": "TL (m)",
        }  # fmt: skip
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
        lines += [
            "",
            "| metric | " + ("mean ± std" if self.runs > 1 else "value") + " |",
            "|---|---|",
        ]
        for name, label in labels.items():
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


MAX_RESULTS_BYTES = 1024 * 1024 * 1024
"""The largest results file :func:`evaluate` reads back to resume (a guard against a wrong path)."""


def _read_results(path: Path) -> tuple[dict[str, Any] | None, list[EpisodeRow]]:
    """The settings header and the rows of a results file.

    A damaged last line (a row cut off by an interruption) is dropped, and a
    last line without its newline gets one, rewriting the file so that
    appending goes on cleanly; a damaged line before the last is an error.
    """
    if not path.exists():
        return None, []
    if not path.is_file():
        raise DatasetError(f"{path}: not a regular file; expected a results file (JSONL)")
    size = path.stat().st_size
    if size > MAX_RESULTS_BYTES:
        raise DatasetError(f"{path}: {size} bytes, over the {MAX_RESULTS_BYTES}-byte results limit")
    with path.open("rb") as file:
        data = file.read(MAX_RESULTS_BYTES + 1)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise DatasetError(f"{path}: not UTF-8 text; expected a results file (JSONL)") from err
    lines = text.splitlines()
    settings: dict[str, Any] | None = None
    rows: list[EpisodeRow] = []
    damaged = False
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            if number == 1 and line.startswith('{"settings"'):
                header = json.loads(line)
                if not isinstance(header, dict) or not isinstance(header.get("settings"), dict):
                    raise ValueError("not a settings header")
                settings = header["settings"]
                continue
            rows.append(EpisodeRow.model_validate_json(line))
        except (ValueError, RecursionError) as err:
            if number != len(lines):
                raise DatasetError(
                    f"{path}:{number}: damaged result row before the end of the file"
                ) from err
            damaged = True
    if damaged or (text and not text.endswith("\n")):
        head = [] if settings is None else [json.dumps({"settings": settings}) + "\n"]
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(
            "".join(head + [row.model_dump_json() + "\n" for row in rows]), encoding="utf-8"
        )
        os.replace(tmp, path)
    return settings, rows


def _check_picklable(pool: concurrent.futures.Executor, **factories: Any) -> None:
    if not isinstance(pool, concurrent.futures.ProcessPoolExecutor):
        return
    for name, factory in factories.items():
        try:
            pickle.dumps(factory)
        except Exception as err:  # pickling raises several types; each means the same here
            raise InvalidInputError(
                f"{name}: a process pool needs a picklable factory (a module-level function or "
                f"class instance, not a lambda or local function), got {factory!r}: {err}"
            ) from err


def _differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    keys = sorted(set(old) | set(new))
    return [
        f"{k}: {old.get(k)!r} then, {new.get(k)!r} now" for k in keys if old.get(k) != new.get(k)
    ]


def evaluate(
    episodes: Iterable[Episode],
    make_environment: Callable[[], Environment],
    make_navigator: Callable[[Environment], Navigator],
    executor: concurrent.futures.Executor | None = None,
    *,
    runs: int = 1,
    workers: int = 4,
    results_path: str | os.PathLike[str] | None = None,
    distance: DistanceKind = "geodesic",
    success_distance: float = metrics.SUCCESS_DISTANCE_M,
    require_stop: bool = True,
    inclusive: bool = False,
    progress: bool = True,
    settings: dict[str, Any] | None = None,
    fresh: bool = False,
    protocol: str | None = None,
    dtw: str = "exact",
    prices: Mapping[str, Price] | None = None,
    max_cost_usd: float | None = None,
) -> Report:
    """Run ``episodes`` (``runs`` times each) and report their metrics.

    Args:
        episodes: the episodes (``load_r2r_ce(...)`` or the simulator's).
        make_environment: builds a fresh :class:`Environment` (called once per
            episode run, in the worker). Must be picklable for a process pool.
        make_navigator: builds the :class:`Navigator` for an environment
            (``Navigator(mllm, env.sensor, env.robot, ...)``).
        executor: any ``concurrent.futures.Executor`` (Dask's
            ``Client.get_executor()``, a ``ProcessPoolExecutor``, ...); a
            thread pool of ``workers`` threads when None.
        runs: repeated runs of every episode (the paper: four).
        results_path: a JSONL file that receives each row as it finishes,
            after a first line recording the settings; when it exists and its
            settings equal this run's, rows already there without an error are
            kept and their episodes skipped (resume); only the episodes and
            runs asked for now are reported.
        settings: what else defines the run (MLLM, model, agent config,
            seeds, ...), JSON-ready; recorded in the results file with the
            success rule and the episode ids, and compared on resume.
        fresh: start the results file over instead of resuming.
        protocol: a named success rule (``"vlnce"``, ``"smartway"``,
            ``"opennav"``, ``"real_robot"``; ``metrics.PROTOCOLS``) that sets
            ``success_distance``, ``require_stop`` and ``inclusive``.
        dtw: ``"exact"`` or ``"fastdtw"`` (VLN-CE's, an optional extra).
        prices: the price table for costs (``costs.PRICES`` by default).
        max_cost_usd: stop launching episodes once the finished ones cost this
            much (finished rows are kept; the report says it stopped).
        distance: ``"geodesic"`` (the environment's) or ``"euclidean"``
            (explicit fallback; recorded in the report).
        success_distance, require_stop, inclusive: the success rule
            (VLN-CE: 3.0 m, stop required, strict ``<``).
        progress: show a tqdm progress bar with the running SR.

    A worker process that dies (out of memory, a crash in native code) makes
    its episode an error row; the other episodes go on in a fresh pool.

    Raises:
        InvalidInputError: bad arguments (no episodes, runs < 1, an unknown
            distance, a factory a process pool cannot pickle).
        DatasetError: the results file was written with other settings (pass
            ``fresh=True``), or is damaged before its last line.
    """
    todo_episodes = list(episodes)
    if not todo_episodes:
        raise InvalidInputError("episodes: expected at least one episode, got none")
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise InvalidInputError(f"runs: expected a positive integer, got {runs!r}")
    if distance not in ("geodesic", "euclidean"):
        raise InvalidInputError(f"distance: expected 'geodesic' or 'euclidean', got {distance!r}")
    if protocol is not None:
        rule = metrics.PROTOCOLS.get(protocol)
        if rule is None:
            raise InvalidInputError(
                f"protocol: expected one of {', '.join(metrics.PROTOCOLS)}, got {protocol!r}"
            )
        success_distance, require_stop, inclusive = (
            rule.success_distance, rule.require_stop, rule.inclusive,
        )  # fmt: skip
    if dtw not in metrics.DTW_MODES:
        raise InvalidInputError(f"dtw: expected one of {metrics.DTW_MODES}, got {dtw!r}")
    if max_cost_usd is not None:
        max_cost_usd = _checks.non_negative("max_cost_usd", max_cost_usd, "USD")
    recorded = {
        **(settings or {}),
        "protocol": protocol,
        "dtw": dtw,
        "episodes": sorted({str(e.episode_id) for e in todo_episodes}),
        "runs": runs,
        "distance": distance,
        "success_distance": success_distance,
        "require_stop": require_stop,
        "inclusive": inclusive,
    }
    recorded = json.loads(json.dumps(recorded, default=str))  # as it will read back
    wanted = {(str(e.episode_id), r) for r in range(runs) for e in todo_episodes}
    path = Path(results_path) if results_path is not None else None
    done: dict[tuple[str, int], EpisodeRow] = {}
    if path is not None:
        if fresh and path.exists():
            path.unlink()
        previous, old_rows = _read_results(path)
        if previous is None and old_rows:
            raise DatasetError(
                f"{path}: results without a settings line (an older format); pass fresh=True "
                "(--fresh) to start over"
            )
        if previous is not None:
            same = {k: previous.get(k) for k in recorded if k != "episodes"}
            now = {k: v for k, v in recorded.items() if k != "episodes"}
            if same != now or set(previous) - set(recorded):
                raise DatasetError(
                    f"{path}: written by a run with other settings ("
                    + "; ".join(_differences(previous, recorded))[:400]
                    + "); pass fresh=True (--fresh) to start over, or another results file"
                )
        for row in old_rows:
            if row.error is None and row.key in wanted:
                done[row.key] = row
        if previous is None:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps({"settings": recorded}) + "\n", encoding="utf-8")
    jobs = [
        (e, r) for r in range(runs) for e in todo_episodes if (str(e.episode_id), r) not in done
    ]
    rows: dict[tuple[str, int], EpisodeRow] = dict(done)
    own = executor is None
    pool = (
        concurrent.futures.ThreadPoolExecutor(max_workers=workers) if executor is None else executor
    )
    _check_picklable(pool, make_environment=make_environment, make_navigator=make_navigator)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs) + len(done), initial=len(done), unit="episode", desc="evaluate")
    handle = path.open("a", encoding="utf-8") if path is not None else None

    def record(row: EpisodeRow) -> None:
        rows[row.key] = row
        if handle is not None:
            handle.write(row.model_dump_json() + "\n")
            handle.flush()
        if bar is not None:
            finished = [r.success for r in rows.values() if r.success is not None]
            sr = 100.0 * sum(finished) / len(finished) if finished else math.nan
            bar.set_postfix(SR=f"{sr:.1f}", errors=sum(1 for r in rows.values() if r.error))
            bar.update(1)

    # one episode run with this evaluation's settings (a partial of a module-level function
    # pickles, so process pools and Dask take it)
    job = functools.partial(
        run_episode,
        make_environment=make_environment,
        make_navigator=make_navigator,
        distance=distance,
        success_distance=success_distance,
        require_stop=require_stop,
        inclusive=inclusive,
        dtw=dtw,
        prices=prices,
    )

    def submit(target: concurrent.futures.Executor, episode: Episode, run: int) -> Any:
        return target.submit(job, episode, run=run)

    stopped: str | None = None

    def spent() -> float:
        return sum(r.cost_usd or 0.0 for r in rows.values())

    spare: concurrent.futures.Executor | None = None
    try:
        futures = {submit(pool, episode, run): (episode, run) for episode, run in jobs}
        broken: list[tuple[Episode, int]] = []
        for future in concurrent.futures.as_completed(futures):
            if future.cancelled():
                continue
            try:
                record(future.result())
            except concurrent.futures.BrokenExecutor:
                broken.append(futures[future])
            if max_cost_usd is not None and stopped is None and spent() >= max_cost_usd:
                cancelled = sum(1 for f in futures if f.cancel())
                stopped = (
                    f"the spending cap of ${max_cost_usd:g} was reached (${spent():.4f}); "
                    f"{cancelled} episode run(s) not launched"
                )
        # a dead worker breaks the whole pool: every unfinished job fails with it. Each is run
        # again alone in a fresh one-worker pool; the one that kills its worker again is the
        # culprit and becomes an error row.
        for episode, run in broken:
            if spare is None:
                spare = concurrent.futures.ProcessPoolExecutor(max_workers=1)
            try:
                record(submit(spare, episode, run).result())
            except concurrent.futures.BrokenExecutor as err:
                spare.shutdown(wait=False, cancel_futures=True)
                spare = None
                record(
                    EpisodeRow(
                        episode_id=str(episode.episode_id),
                        run=run,
                        scene=episode.scene_id,
                        distance=distance,
                        error=f"the worker process running this episode died ({type(err).__name__})",
                    )
                )
    finally:
        if handle is not None:
            handle.close()
        if bar is not None:
            bar.close()
        if own:
            pool.shutdown(wait=True)
        if spare is not None:
            spare.shutdown(wait=True)
    order = {
        (str(e.episode_id), r): i
        for i, (e, r) in enumerate((e, r) for r in range(runs) for e in todo_episodes)
    }
    ordered = sorted(
        (r for r in rows.values() if r.key in wanted), key=lambda r: order.get(r.key, len(order))
    )
    return Report.from_rows(
        ordered,
        distance=distance,
        success_distance=success_distance,
        require_stop=require_stop,
        inclusive=inclusive,
        protocol=protocol,
        dtw=dtw,
        settings=recorded,
        stopped=stopped,
    )
