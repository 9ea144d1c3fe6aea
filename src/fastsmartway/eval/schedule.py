"""Scheduling an evaluation's episode runs on an executor: the spending cap that holds (money is
reserved before it is spent), and the re-run of jobs a dead worker took down with its pool
(``docs/evaluation.md``, "What a paid run guarantees")."""

from __future__ import annotations

import concurrent.futures
import json
import os
import pickle
from collections.abc import Callable, Sequence
from typing import Any

from ..coordination import LocalState, SharedState
from ..episode import Episode
from ..errors import DatasetError, InvalidInputError
from .results import EpisodeRow

__all__ = ["Budget", "check_picklable", "read_ledger", "run_jobs"]

Job = tuple[Episode, int]


class Budget:
    """The money of one evaluation: what finished runs cost, what running ones have spent so
    far, and the cap. Shared by the scheduler and every running episode, which asks before each
    model call (:meth:`may_call`) and reports each step's cost (:meth:`spend`).

    The counters are a :class:`~fastsmartway.coordination.SharedState` (in this process for
    threads, a manager for a process pool, Dask's primitives for a Dask client's executor).
    Every step's spend is also appended to the ``ledger`` file beside the results, as it
    happens, so that a run killed mid-episode (``kill -9``) leaves its spend behind for the next
    invocation's cap (``docs/evaluation.md``, "A cap that holds").

    Args:
        max_usd: the cap (None: no cap, nothing is checked; the ledger is still written).
        spent_usd: what earlier invocations spent (the ledger's total, else the file's rows).
        step_usd: the dearest step seen so far, the first estimate of a call.
        state: where the counters live (by default in this process).
        ledger: the spend ledger to append to, or None.
    """

    def __init__(
        self,
        max_usd: float | None,
        spent_usd: float = 0.0,
        *,
        step_usd: float = 0.0,
        state: SharedState | None = None,
        ledger: str | os.PathLike[str] | None = None,
    ):
        self.max_usd = max_usd
        initial = {"done": float(spent_usd), "step_max": float(step_usd)}
        self._state: SharedState = LocalState(initial) if state is None else state
        if state is not None:
            with state.held() as live:
                live.update(initial)
        self.ledger = None if ledger is None else os.fspath(ledger)

    @property
    def handle(self) -> Budget | None:
        """What a running episode is given: this budget, or None when there is neither a cap
        nor a ledger."""
        return None if self.max_usd is None and self.ledger is None else self

    @property
    def spent_usd(self) -> float:
        """Finished runs' cost plus what running ones have spent so far."""
        with self._state.held() as live:
            return _spent(live)

    @property
    def step_usd(self) -> float:
        """The dearest step seen so far (unknown-usage calls at their ceiling)."""
        with self._state.held() as live:
            return float(live["step_max"])

    def may_call(self, key: str, next_call_usd: float | None = None) -> bool:
        """Whether the next model call of run ``key`` fits under the cap: the spend so far
        (every run's, reservations of calls in flight included) plus that call's estimate (the
        dearest step seen so far, when not given). A call allowed is reserved at once, so
        workers checking at the same moment cannot all pass on the same dollars."""
        if self.max_usd is None:
            self._write({"key": key, "pending": 0.0})  # no cap: a resumed one still counts it
            return True
        with self._state.held() as live:
            estimate = live["step_max"] if next_call_usd is None else next_call_usd
            if _spent(live) + estimate > self.max_usd:
                return False
            live[f"pending:{key}"] = estimate
        self._write({"key": key, "pending": estimate})  # before the call: a kill leaves it
        return True

    def spend(self, key: str, usd: float) -> None:
        """Run ``key`` spent ``usd`` on one step (its reservation, if any, is released); the
        ledger gets a line at once."""
        self._record(key, usd)
        with self._state.held() as live:
            live.pop(f"pending:{key}", None)
            live[key] = live.get(key, 0.0) + usd
            live["step_max"] = max(live["step_max"], usd)

    def _record(self, key: str, usd: float) -> None:
        self._write({"key": key, "usd": usd})

    def _write(self, line: dict[str, Any]) -> None:
        if self.ledger is not None:
            with open(self.ledger, "a", encoding="utf-8") as file:  # one short line: appended
                file.write(json.dumps(line) + "\n")  # whole (O_APPEND)

    def finish(self, key: str, row: EpisodeRow) -> None:
        """Run ``key`` ended: it counts as the larger of its row's cost and what it reported
        step by step (which holds unknown-usage calls at their ceiling)."""
        with self._state.held() as live:
            counted = live.pop(key, 0.0)
            live.pop(f"pending:{key}", None)
            live["done"] = live["done"] + max(counted, row.cost_usd or 0.0)
        if (row.cost_usd or 0.0) > counted:
            self._record(key, (row.cost_usd or 0.0) - counted)
        self._write({"key": key, "closed": True})  # a call reserved and never spent is done
        if self.max_usd is not None and row.cost_usd is None and row.total_tokens:
            self.unpriced = row.model or "(no model name)"

    unpriced: str | None = None
    """A model whose tokens had no price: the cap cannot hold, nothing more is launched."""

    def may_launch(self, running: Sequence[str], episode_usd: float | None) -> bool:
        """Whether one more run may start: spent + reserved < cap, where reserved covers each
        running run (``running``: their keys) and the new one at ``episode_usd`` each (the
        mean cost of finished runs), or what a running one has already spent when more.
        Before any run has finished the reservation is 0 and the per-call check holds."""
        if self.max_usd is None:
            return True
        if self.unpriced is not None:
            return False
        estimate = episode_usd or 0.0
        with self._state.held() as live:
            done = live["done"]
            committed = sum(
                max(live.get(k, 0.0) + live.get(f"pending:{k}", 0.0), estimate) for k in running
            )
        return bool(done + committed + estimate < self.max_usd)

    def close(self) -> None:
        self._state.close()


def _spent(live: dict[str, Any]) -> float:
    return float(sum(v for k, v in live.items() if k != "step_max"))


def read_ledger(path: str | os.PathLike[str]) -> tuple[float, float]:
    """The total and the dearest step of a spend ledger (:class:`Budget`), read as an untrusted
    file: at most ``MAX_LEDGER_BYTES``; a last line cut off by a kill is left out.

    A ledger has three kinds of line, each with the run's ``key``: ``pending`` (a call reserved,
    written before it is made), ``usd`` (a step's dollars, which settles the run's reservation)
    and ``closed`` (the run ended). A reservation neither settled nor closed is a call a killed
    invocation had in flight: it counts at the dearest step (or its own estimate, when more).

    Raises:
        DatasetError: too large, or a complete line that is none of those.
    """
    name = os.fspath(path)
    with open(name, "rb") as file:
        data = file.read(MAX_LEDGER_BYTES + 1)
    if len(data) > MAX_LEDGER_BYTES:
        raise DatasetError(f"{name}: over {MAX_LEDGER_BYTES} bytes; not a spend ledger")
    total, dearest = 0.0, 0.0
    open_calls: dict[str, float] = {}
    for number, line in enumerate(data.split(b"\n")[:-1], start=1):  # the last piece: no newline
        try:
            entry = json.loads(line)
            key = str(entry["key"])
            if "usd" in entry:
                usd = _dollars(entry["usd"])
                total, dearest = total + usd, max(dearest, usd)
                open_calls.pop(key, None)
            elif "pending" in entry:
                open_calls[key] = _dollars(entry["pending"])
            elif entry.get("closed") is True:
                open_calls.pop(key, None)
            else:
                raise ValueError("expected usd, pending or closed")
        except (ValueError, KeyError, TypeError) as err:
            raise DatasetError(f"{name}:{number}: not a spend line ({err})") from err
    return total + sum(max(e, dearest) for e in open_calls.values()), dearest


def _dollars(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < 1e9:
        raise ValueError(f"expected dollars >= 0, got {value!r:.40}")
    return float(value)


MAX_LEDGER_BYTES = 64 * 1024 * 1024
"""The largest spend ledger read back (a line per step: millions of steps)."""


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
        error_type="BrokenProcessPool",
    )


def _mean_cost(rows: Sequence[EpisodeRow]) -> float | None:
    costs = [r.cost_usd for r in rows if r.cost_usd is not None and r.error is None]
    return sum(costs) / len(costs) if costs else None


def run_jobs(
    jobs: Sequence[Job],
    job: Callable[..., EpisodeRow],
    pool: concurrent.futures.Executor,
    record: Callable[[EpisodeRow], None],
    budget: Budget,
    distance: str,
    workers: int,
    known: Sequence[EpisodeRow] = (),
) -> str | None:
    """Run every job on ``pool``, at most ``workers`` at a time, handing each row to ``record``;
    returns why the run stopped launching (the cap), or None.

    A run is launched only while the budget allows it (:meth:`Budget.may_launch`, reserving
    the mean cost of the runs finished so far, ``known`` ones of a resumed file included). A dead
    worker breaks the whole pool: every unfinished job fails with it; each is run again alone
    in a fresh one-worker pool, under the same cap, and the one that kills its worker again
    is the culprit and becomes an error row.
    """
    queue = list(jobs)
    finished: list[EpisodeRow] = list(known)
    running: dict[concurrent.futures.Future[EpisodeRow], Job] = {}
    broken: list[Job] = []
    stopped: str | None = None

    def finish(row: EpisodeRow, key: Job) -> None:
        budget.finish(_key(key), row)
        finished.append(row)
        record(row)

    while queue or running:
        while queue and len(running) < workers and stopped is None and not broken:
            if not budget.may_launch([_key(k) for k in running.values()], _mean_cost(finished)):
                stopped = _capped(budget, len(queue))
                break
            episode, run = queue.pop(0)
            running[pool.submit(job, episode, run=run, budget=budget.handle)] = (episode, run)
        if not running:
            break
        done, _ = concurrent.futures.wait(running, return_when=concurrent.futures.FIRST_COMPLETED)
        for future in done:
            key = running.pop(future)
            try:
                finish(future.result(), key)
            except concurrent.futures.BrokenExecutor:
                broken.append(key)
        if broken and not running:
            break  # the pool is dead: what is left runs in a fresh one below
    if not broken:
        return stopped  # what is left in the queue was held back by the cap: it stays to resume
    # the pool died: its failed jobs, and those it never started, run one by one in fresh pools
    rest = broken + ([] if stopped else queue)
    capped = _rerun_alone(rest, job, record=finish, budget=budget, distance=distance)
    return stopped or capped


def _key(job: Job) -> str:
    return f"{job[0].episode_id}#{job[1]}"


def _capped(budget: Budget, left: int) -> str:
    if budget.unpriced is not None:
        return (
            f"the model {budget.unpriced!r} has no price, so the spending cap cannot hold; "
            f"{left} episode run(s) not launched (give its prices)"
        )
    return (
        f"the spending cap of ${budget.max_usd:g} would be passed (${budget.spent_usd:.4f} spent "
        f"or reserved); {left} episode run(s) not launched"
    )


def _rerun_alone(
    queue: list[Job],
    job: Callable[..., EpisodeRow],
    *,
    record: Callable[[EpisodeRow, Job], None],
    budget: Budget,
    distance: str,
) -> str | None:
    spare: concurrent.futures.Executor | None = None
    try:
        for index, (episode, run) in enumerate(queue):
            if not budget.may_launch([], None):
                return _capped(budget, len(queue) - index)  # the cap holds for re-runs too
            if spare is None:
                spare = concurrent.futures.ProcessPoolExecutor(max_workers=1)
            try:
                row = spare.submit(job, episode, run=run, budget=budget.handle).result()
            except concurrent.futures.BrokenExecutor as err:
                spare.shutdown(wait=False, cancel_futures=True)
                spare = None
                row = _worker_died(episode, run, distance, err)
            record(row, (episode, run))
    finally:
        if spare is not None:
            spare.shutdown(wait=True)
    return None
