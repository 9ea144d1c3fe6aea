"""The navigator's perception: the sensor call and its views checked, described and scanned, and
the tagger's calls, one at a time and under a deadline, every billed call counted
(``docs/navigator.md``, ``docs/latency.md``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from .asking import error_text
from .camera import View, wrap_deg
from .clearance import ObstacleScan, scan_obstacles
from .describe import (
    DescriberConfig,
    SpatialDescription,
    describe_frontal,
    describe_panorama,
    scan_views,
)
from .errors import Ending, InvalidInputError, ending_of
from .hardware import Hardware, HardwareClosedError
from .protocols import NoTagger, Tagger, Usage
from .records import sum_usage
from .tasks import ScopeClosedError, Task, TaskScope

__all__ = [
    "MAX_TAGS_PER_IMAGE",
    "MAX_TAG_CHARS",
    "PerceptionError",
    "Seen",
    "Tagged",
    "Tagging",
    "perceive",
    "view_problems",
]

MAX_TAG_CHARS = 40
"""The longest object name a prompt shows (longer names are cut, with a note)."""
MAX_TAGS_PER_IMAGE = 20
"""The most object names a prompt shows per image (the rest are dropped, with a note)."""

Clock = Callable[[], float]


class PerceptionError(Exception):
    """The sensor failed or its views are unusable: the episode ends. ``error_type`` names the
    cause's class, ``ended_by`` whose failure it is (the infrastructure's, unless the cause's
    type says otherwise); ``seconds`` holds the stage timings measured before it."""

    def __init__(
        self, reason: str, error_type: str, ended_by: Ending = "infrastructure", **seconds: float
    ) -> None:
        super().__init__(reason)
        self.error_type = error_type
        self.ended_by = ended_by
        self.seconds = seconds


def view_problems(views: Any, yaws_deg: Sequence[float]) -> list[str]:
    """What is wrong with ``views`` as the answer to ``observe(yaws_deg)``: a list, one
    :class:`~fastsmartway.View` per yaw in order, each at its yaw (modulo 360), with depth and
    an RGB image. The one rule the navigator and :func:`fastsmartway.testing.check_sensor`
    share; empty when the views are usable."""
    if not isinstance(views, list):
        return [f"observe() returned {type(views).__name__}, not a list"]
    if len(views) != len(yaws_deg):
        return [f"observe({len(yaws_deg)} yaws) returned {len(views)} views"]
    kinds = [type(v).__name__ for v in views if not isinstance(v, View)]
    if kinds:
        return [f"observe() returned {', '.join(sorted(set(kinds)))}, not Views"]
    if not all(
        abs(wrap_deg(v.yaw_deg - float(y))) < 1e-6 for v, y in zip(views, yaws_deg, strict=True)
    ):
        got = [v.yaw_deg for v in views]
        return [f"asked for views at yaws {[float(y) for y in yaws_deg]}, got {got}"]
    problems = [f"view {i}: no depth" for i, v in enumerate(views) if v.depth is None]
    missing = [i for i, view in enumerate(views) if view.rgb is None]
    if missing:
        problems.append(f"views {missing} have no RGB image for the prompt")
    return problems


@dataclass(frozen=True, slots=True)
class Tagged:
    """What one step's tagging gave: the tags, notes, the tagger's calls (0 without a tagger),
    the tokens reported, the calls billed whose tokens are unknown, seconds."""

    tags: list[list[str]]
    notes: tuple[str, ...] = ()
    calls: int = 0
    usage: Usage | None = None
    usage_unknown: int = 0
    seconds: float = 0.0


@dataclass(frozen=True, slots=True)
class Seen:
    """One observation: the views, their description and obstacle scan, the tags, and notes."""

    views: list[View]
    description: SpatialDescription
    obstacles: ObstacleScan
    tags: list[list[str]]
    notes: tuple[str, ...]
    seconds: dict[str, float]
    tagged: Tagged | None = None

    @property
    def images(self) -> list[Any]:
        return [view.rgb for view in self.views]

    def with_tags(self, tagged: Tagged) -> Seen:
        return dataclasses.replace(
            self, tags=tagged.tags, tagged=tagged,
            seconds={**self.seconds, "tagging": tagged.seconds},
        )  # fmt: skip


def perceive(
    hardware: Hardware,
    yaws: Sequence[float],
    panorama: bool,
    describer: DescriberConfig,
    clock: Clock,
) -> Seen:
    """Views at ``yaws`` through the robot's owner, checked, described and scanned (untagged).

    Raises:
        PerceptionError: the sensor failed or its views are unusable.
        HardwareClosedError: the episode halted the robot before the call.
    """
    t = clock()
    try:
        views = hardware.observe(yaws)
    except HardwareClosedError:
        raise
    except Exception as err:
        raise PerceptionError(
            f"sensor error: {error_text(err)}", type(err).__name__, ending_of(err),
            perception=clock() - t,
        ) from err  # fmt: skip
    perception = clock() - t
    problems = view_problems(views, yaws)
    if problems:
        raise PerceptionError(
            f"sensor error: {'; '.join(problems)[:500]}", "InvalidInputError", perception=perception
        )
    t = clock()
    try:
        # one scan of every column of every view serves the sentences and the safety clamp
        # (docs/safety.md)
        scan = scan_views(views, describer)
        describe = describe_panorama if panorama else describe_frontal
        description, obstacles = describe(scan), scan_obstacles(scan)
    except InvalidInputError as err:
        raise PerceptionError(
            f"sensor error: unusable views: {err}", type(err).__name__,
            perception=perception, describe=clock() - t,
        ) from err  # fmt: skip
    seconds = {"perception": perception, "describe": clock() - t}
    return Seen(views=views, description=description, obstacles=obstacles,
                tags=[[] for _ in views], notes=(), seconds=seconds)  # fmt: skip


def _bounded(tags: Any, n_images: int) -> tuple[list[list[str]], list[str]]:
    """The tagger's answer as lists of names within the prompt's budget, and what was cut.

    Raises:
        InvalidInputError: not one list of names per image.
    """
    if (
        not isinstance(tags, (list, tuple))
        or len(tags) != n_images
        or not all(
            isinstance(names, (list, tuple)) and all(isinstance(n, str) for n in names)
            for names in tags
        )
    ):
        raise InvalidInputError(f"tagger: expected {n_images} lists of names, got {tags!r:.120}")
    kept, cut = [], []
    for i, names in enumerate(tags, start=1):
        long = sum(1 for n in names if len(n) > MAX_TAG_CHARS)
        if long:
            cut.append(f"image {i}: {long} names over {MAX_TAG_CHARS} characters cut")
        if len(names) > MAX_TAGS_PER_IMAGE:
            cut.append(f"image {i}: {len(names)} names, the first {MAX_TAGS_PER_IMAGE} kept")
        kept.append([n[:MAX_TAG_CHARS] for n in names[:MAX_TAGS_PER_IMAGE]])
    return kept, cut


class Tagging:
    """The navigator's use of its tagger: one call at a time (never two on the same tagger,
    across steps and episodes), each under ``timeout_s`` when given, run in the episode's
    scope; a call past its deadline is abandoned: the step goes on with no tags, nothing it
    returns is used, and its tokens are counted when it ends (or counted unknown when the
    episode ends first). Never raises for the tagger's faults: they are the recorded fallback
    of no tags.

    A tagger is billed when it has a ``last_usage`` attribute (:class:`~fastsmartway.MLLMTagger`):
    each call's tokens are read from it, whether the reply parsed or not.
    """

    def __init__(
        self, tagger: Tagger, clock: Clock, timeout_s: float | None, *, beside: bool = False
    ) -> None:
        self.tagger, self.clock, self.timeout_s = tagger, clock, timeout_s
        self.beside = beside and self.active  # the tagger runs while the model decides
        # the step's call beside the decision, and when it started
        self._pending: tuple[Task[Tagged] | Tagged, float, int] | None = None
        # the last call abandoned past its deadline (it keeps the next from starting while it
        # runs), its step, and whether its tokens are accounted for (as unknown, when an
        # episode ended before it did); what ended abandoned calls left to count
        self._abandoned: Task[Tagged] | None = None
        self._abandoned_step = 0
        self._accounted = False
        self._owed: list[Tagged] = []

    @property
    def active(self) -> bool:
        return not isinstance(self.tagger, NoTagger)

    @property
    def billed(self) -> bool:
        return hasattr(self.tagger, "last_usage")

    def call(self, images: list[Any]) -> Tagged:
        """One tagger call, in this thread: tags, notes, tokens, seconds."""
        t = self.clock()
        if not self.active:
            return Tagged(tags=[[] for _ in images], seconds=self.clock() - t)
        usage: Usage | None = None
        try:
            raw = self.tagger.tag(images)
            usage = self._usage()
            tags, cut = _bounded(raw, len(images))
            notes = (f"tags cut to the prompt's budget: {'; '.join(cut)}",) if cut else ()
            unknown = int(self.billed and usage is None)
            return Tagged(tags=tags, notes=notes, calls=1, usage=usage, usage_unknown=unknown,
                          seconds=self.clock() - t)  # fmt: skip
        except Exception as err:  # recorded fallback: the step goes on without tags
            usage = usage or self._usage()  # a reply that did not parse was billed all the same
            note = f"tagging failed, continuing without object tags: {error_text(err)}"
            return Tagged(tags=[[] for _ in images], notes=(note[:500],), calls=1, usage=usage,
                          seconds=self.clock() - t)  # fmt: skip

    def _usage(self) -> Usage | None:
        usage = getattr(self.tagger, "last_usage", None)
        return usage if isinstance(usage, Usage) else None

    def start(self, scope: TaskScope, images: list[Any], step: int) -> Task[Tagged] | Tagged:
        """Start a call in ``scope``; or, when an abandoned call still runs, no tags now."""
        self._settle()
        if self._abandoned is not None:
            note = (f"tagging skipped: the tagger is still busy with step {self._abandoned_step}'s "
                    "abandoned call (one call at a time)")  # fmt: skip
            return Tagged(tags=[[] for _ in images], notes=(note,))
        try:
            return scope.start("fastsmartway-tagging", self.call, images)
        except ScopeClosedError:
            note = "tagging not started: the episode is ending"
            return Tagged(tags=[[] for _ in images], notes=(note,))

    def wait(self, task: Task[Tagged] | Tagged, started: float, n: int, step: int) -> Tagged:
        """The call's tags, waiting until ``timeout_s`` after ``started`` at most; past it the
        call is abandoned and the step has no tags."""
        if isinstance(task, Tagged):
            return task
        left = None if self.timeout_s is None else max(0.0, started + self.timeout_s - self.clock())
        if task.wait(left):
            return task.result()
        self.abandon(task, step)
        note = (f"tagging abandoned: no tags within {self.timeout_s:g} s; continuing without "
                "object tags (its tokens are counted when it ends)")  # fmt: skip
        return Tagged(tags=[[] for _ in range(n)], notes=(note,), calls=1,
                      seconds=self.clock() - started)  # fmt: skip

    def look(self, scope: TaskScope, seen: Seen, step: int, notes: list[str]) -> Seen:
        """``seen`` tagged now; or, beside the decision, untagged with the call started."""
        if self.beside:
            self._pending = (self.start(scope, seen.images, step), self.clock(), step)
            return seen
        tagged = self.tag(scope, seen.images, step)
        notes.extend(tagged.notes)
        return seen.with_tags(tagged)

    def collect(self, seen: Seen, notes: list[str]) -> Seen:
        """``seen`` with the tags of the call beside the decision (waited for until the tagging
        deadline at most); ``seen`` itself when none was started."""
        pending, self._pending = self._pending, None
        if pending is None:
            return seen
        task, started, step = pending
        tagged = self.wait(task, started, len(seen.views), step)
        notes.extend(tagged.notes)
        return seen.with_tags(tagged)

    def drop_pending(self) -> bool:
        """The episode ends before the call beside the decision was collected: it is abandoned
        (its tokens counted by :meth:`late`); whether there was one running."""
        pending, self._pending = self._pending, None
        if pending is None or not isinstance(pending[0], Task):
            return False
        self.abandon(pending[0], pending[2])
        return True

    def abandon(self, task: Task[Tagged] | Tagged | None, step: int) -> None:
        """A call nothing will wait for: its tokens are counted by :meth:`late`."""
        if isinstance(task, Task):
            self._settle()
            self._abandoned, self._abandoned_step, self._accounted = task, step, False

    def tag(self, scope: TaskScope, images: list[Any], step: int) -> Tagged:
        """Tag now, for a step that waits for its tags: in this thread when there is no
        deadline, else in ``scope`` under it."""
        self._settle()
        if self.timeout_s is None and self._abandoned is None:
            return self.call(images)
        started = self.clock()
        return self.wait(self.start(scope, images, step), started, len(images), step)

    def _settle(self) -> None:
        """An abandoned call that has ended: what it spent is owed to the next record."""
        task, step = self._abandoned, self._abandoned_step
        if task is None or not task.done():
            return
        self._abandoned = None
        if self._accounted:  # counted as unknown when its episode ended
            return
        try:
            got = task.result()
        except BaseException as err:  # the call was abandoned; how it ended is noted
            note = f"step {step}'s abandoned tagging call ended with {err!r:.200}"
            self._owed.append(Tagged(tags=[], notes=(note,)))
            return
        note = f"step {step}'s abandoned tagging call ended; its tags are not used"
        owed = Tagged(tags=[], notes=(note,), usage=got.usage, usage_unknown=got.usage_unknown)
        self._owed.append(owed)

    def late(self, *, ending: bool) -> Tagged | None:
        """What abandoned calls that have ended since spent, to count with this step; at the
        episode's end (``ending``), one still running is counted as usage unknown (and still
        keeps the next call from starting until it ends)."""
        self._settle()
        if ending and self._abandoned is not None and not self._accounted:
            self._accounted = True
            note = (f"step {self._abandoned_step}'s abandoned tagging call had not ended when the "
                    "episode did: its tokens are unknown")  # fmt: skip
            self._owed.append(Tagged(tags=[], notes=(note,), usage_unknown=int(self.billed)))
        owed, self._owed = self._owed, []
        if not owed:
            return None
        return Tagged(
            tags=[], notes=tuple(n for t in owed for n in t.notes),
            usage=sum_usage([t.usage for t in owed]),
            usage_unknown=sum(t.usage_unknown for t in owed),
        )  # fmt: skip
