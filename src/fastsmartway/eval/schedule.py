"""Scheduling an evaluation's episode runs on an executor: the spending cap, and the re-run of
jobs a dead worker took down with its pool (``docs/evaluation.md``)."""

from __future__ import annotations

import concurrent.futures
import pickle
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from ..episode import Episode
from ..errors import InvalidInputError
from .results import EpisodeRow

__all__ = ["Cap", "check_picklable", "run_jobs"]

Job = tuple[Episode, int]


@dataclass
class Cap:
    """A spending cap in USD over the rows recorded so far (None: no cap)."""

    max_usd: float | None
    spent_usd: float = 0.0

    def add(self, row: EpisodeRow) -> None:
        self.spent_usd += row.cost_usd or 0.0

    @property
    def reached(self) -> bool:
        return self.max_usd is not None and self.spent_usd >= self.max_usd


def check_picklable(pool: concurrent.futures.Executor, **factories: Any) -> None:
    """A process pool pickles what it runs: refuse a lambda or local function at once.

    Raises:
        InvalidInputError: naming the factory that does not pickle.
    """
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


def _worker_died(episode: Episode, run: int, distance: str, err: BaseException) -> EpisodeRow:
    return EpisodeRow(
        episode_id=str(episode.episode_id),
        run=run,
        scene=episode.scene_id,
        distance=distance,
        error=f"the worker process running this episode died ({type(err).__name__})",
    )


def run_jobs(
    jobs: Sequence[Job],
    job: Callable[..., EpisodeRow],
    pool: concurrent.futures.Executor,
    record: Callable[[EpisodeRow], None],
    cap: Cap,
    distance: str,
) -> str | None:
    """Run every job on ``pool``, handing each row to ``record`` as it finishes; returns why
    the run stopped early (the cap), or None.

    A dead worker breaks the whole pool: every unfinished job fails with it. Each is run
    again alone in a fresh one-worker pool; the one that kills its worker again is the
    culprit and becomes an error row.
    """
    stopped: str | None = None
    futures = {pool.submit(job, episode, run=run): (episode, run) for episode, run in jobs}
    broken: list[Job] = []
    for future in concurrent.futures.as_completed(futures):
        if future.cancelled():
            continue
        try:
            row = future.result()
        except concurrent.futures.BrokenExecutor:
            broken.append(futures[future])
            continue
        cap.add(row)
        record(row)
        if cap.reached and stopped is None:
            cancelled = sum(1 for f in futures if f.cancel())
            stopped = (
                f"the spending cap of ${cap.max_usd:g} was reached (${cap.spent_usd:.4f}); "
                f"{cancelled} episode run(s) not launched"
            )
    spare: concurrent.futures.Executor | None = None
    try:
        for episode, run in broken:
            if spare is None:
                spare = concurrent.futures.ProcessPoolExecutor(max_workers=1)
            try:
                row = spare.submit(job, episode, run=run).result()
            except concurrent.futures.BrokenExecutor as err:
                spare.shutdown(wait=False, cancel_futures=True)
                spare = None
                row = _worker_died(episode, run, distance, err)
            cap.add(row)
            record(row)
    finally:
        if spare is not None:
            spare.shutdown(wait=True)
    return stopped
