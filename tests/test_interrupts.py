"""Ctrl-C anywhere in an episode (docs/failures.md, "Where an interrupt lands"): a real SIGINT
sent to the main thread at many points of a streamed episode with early action, the look-ahead
and tags beside the decision, with timed fakes and with the Stretch adapter over a real-time
stand-in of stretch_body. After ``run()`` raises: no robot or sensor call starts, Stop is the
last command, no two robot calls overlapped and none overlapped a sensor call, no thread of the
navigator is alive half a second later; the Stretch base travels no further than its braking
distance (plus one control period at full speed) after the interrupt."""

from __future__ import annotations

import itertools
import signal
import threading
import time

import pytest

import replies
from fastsmartway import (
    AgentConfig,
    Completion,
    MotionResult,
    Navigator,
    Pose,
    Stop,
    Usage,
)
from fastsmartway.robots.stretch import StretchRobot
from fastsmartway.testing import make_view
from stretch_realtime import RealTimeStretch, camera

SCRIPT = [replies.initial(1, 1.0), replies.step("A", 2, 0.8), replies.step("B", 1, 0.6, 30),
          replies.step("E")]  # fmt: skip


class Timeline:
    """Every robot, sensor and tagger call: (kind, what, thread, start, end)."""

    def __init__(self):
        self.lock = threading.Lock()
        self.calls = []

    def enter(self, kind, what):
        entry = [kind, what, threading.current_thread().name, time.monotonic(), None]
        with self.lock:
            self.calls.append(entry)
        return entry

    @staticmethod
    def leave(entry):
        entry[4] = time.monotonic()


class Trigger:
    """Sends SIGINT to the main thread when the named point is reached for the n-th time."""

    def __init__(self, point=None, n=1):
        self.point, self.n = point, n
        self.seen: dict[str, int] = {}
        self.fired_at = None
        self.main = threading.main_thread().ident

    def at(self, point):
        count = self.seen[point] = self.seen.get(point, 0) + 1
        if self.fired_at is None and point == self.point and count == self.n:
            self.fire()

    def fire(self):
        self.fired_at = time.monotonic()
        signal.pthread_kill(self.main, signal.SIGINT)


class TimedRobot:
    """A base whose Move takes real time (turn, then drive), polling a stop request."""

    def __init__(self, timeline, trigger, turn_s=0.12, drive_s=0.15):
        self.timeline, self.trigger = timeline, trigger
        self.turn_s, self.drive_s = turn_s, drive_s
        self.stop = threading.Event()
        self.commands = []

    def request_stop(self):
        self.stop.set()

    def _run(self, seconds, point):
        end = time.monotonic() + seconds
        half = time.monotonic() + seconds / 2
        marked = False
        while time.monotonic() < end:
            if self.stop.is_set():
                return False
            if not marked and time.monotonic() >= half:
                marked = True
                self.trigger.at(point)
            time.sleep(0.003)
        return True

    def execute(self, command):
        entry = self.timeline.enter("robot", type(command).__name__)
        self.commands.append((time.monotonic(), command))
        try:
            if isinstance(command, Stop):
                self.stop.clear()
                return MotionResult(0.0, 0.0)
            self.trigger.at("move start")
            turned = moved = 0.0
            if not self.stop.is_set() and self._run(self.turn_s, "mid turn"):
                turned = command.turn_deg
                if self._run(self.drive_s, "mid drive"):
                    moved = command.forward_m
            return MotionResult(turned, moved)
        finally:
            Timeline.leave(entry)

    def pose(self):
        entry = self.timeline.enter("robot", "pose")
        Timeline.leave(entry)
        return Pose(0.0, 0.0, 0.0)


class TimedSensor:
    """Views after ``capture_s``, the trigger's "mid capture" point half-way."""

    def __init__(self, timeline, trigger, capture_s=0.06):
        self.timeline, self.trigger, self.capture_s = timeline, trigger, capture_s
        self.views = {}

    def observe(self, yaws):
        entry = self.timeline.enter("sensor", f"{len(yaws)} views")
        try:
            time.sleep(self.capture_s / 2)
            self.trigger.at("mid capture")
            time.sleep(self.capture_s / 2)
            return [self._view(float(y)) for y in yaws]
        finally:
            Timeline.leave(entry)

    def _view(self, yaw):
        if yaw not in self.views:
            self.views[yaw] = make_view(yaw, 4.0, depth_size=64, rgb_size=32, seed=int(yaw) % 360)
        return self.views[yaw]


class TimedTagger:
    def __init__(self, timeline, trigger, delay_s=0.08):
        self.timeline, self.trigger, self.delay_s = timeline, trigger, delay_s

    def tag(self, images):
        entry = self.timeline.enter("tagger", "tag")
        try:
            time.sleep(self.delay_s / 2)
            self.trigger.at("mid tagging")
            time.sleep(self.delay_s / 2)
            return [["door"] for _ in images]
        finally:
            Timeline.leave(entry)


class _Stream:
    def __init__(self, owner, text):
        self.owner, self.text = owner, text
        self.closed = False
        self.completion = Completion(text, "m", Usage(100, 20, 120))

    def __iter__(self):
        pieces = [self.text[i : i + 24] for i in range(0, len(self.text), 24)]
        for k, piece in enumerate(pieces):
            time.sleep(self.owner.delta_s)
            self.owner.trigger.at("stream delta")
            if k == len(pieces) - 2:
                self.owner.trigger.at("stream tail")
            yield piece

    def close(self):
        self.closed = True


class StreamingFake:
    """A streaming MLLM over a script: deltas of 24 characters every ``delta_s``."""

    streaming = True

    def __init__(self, script, trigger, delta_s=0.004):
        self.script, self.trigger, self.delta_s = list(script), trigger, delta_s
        self.calls = 0

    def _next(self):
        self.calls += 1
        self.trigger.at("model call")
        return self.script[(self.calls - 1) % len(self.script)]

    def stream(self, prompt, *, response_schema=None):
        return _Stream(self, self._next())

    def complete(self, prompt, *, response_schema=None):
        text = self._next()
        time.sleep(0.05)
        self.trigger.at("mid completion")
        return Completion(text, "m", Usage(100, 20, 120))


class CountingClock:
    """perf_counter, firing the trigger at its n-th reading (a point anywhere in the loop)."""

    def __init__(self, trigger, n=None):
        self.trigger, self.n, self.count = trigger, n, 0

    def __call__(self):
        self.count += 1
        if self.n is not None and self.count == self.n and self.trigger.fired_at is None:
            self.trigger.fire()
        return time.perf_counter()


class BetweenSteps(Navigator):
    """Fires the trigger right after the n-th step returned: the interrupt lands in run()."""

    trigger: Trigger
    after: int | None = None

    def step(self):
        record = super().step()
        if self.after is not None and len(self.records) == self.after:
            self.trigger.fire()
            time.sleep(0.05)
        return record


def _fakes(trigger, tagging="beside", stream=True, clock=None, tagging_timeout_s=None):
    timeline = Timeline()
    robot, sensor = TimedRobot(timeline, trigger), TimedSensor(timeline, trigger)
    mllm = StreamingFake(SCRIPT, trigger)
    if not stream:
        mllm.streaming = False
    config = AgentConfig(obstacle_memory_steps=0)
    nav = BetweenSteps(mllm, sensor, robot, tagger=TimedTagger(timeline, trigger), config=config,
                       tagging=tagging,
                       clock=clock or time.perf_counter,
                       decision_timeout_s=None if stream else 5.0,
                       tagging_timeout_s=tagging_timeout_s)  # fmt: skip
    nav.trigger = trigger
    return nav, robot, timeline


_BEFORE: set[threading.Thread] = set()


def _navigator_threads():
    """The navigator's threads started since the test began (another test's stragglers aside)."""
    return [t.name for t in threading.enumerate()
            if t.name.startswith("fastsmartway") and t not in _BEFORE]  # fmt: skip


@pytest.fixture(autouse=True)
def _threads_before():
    _BEFORE.clear()
    _BEFORE.update(threading.enumerate())


@pytest.fixture(autouse=True)
def _python_sigint():
    """Python's own SIGINT handler (KeyboardInterrupt) for the test: a library loaded by an
    earlier test (distributed, a browser driver) may have installed its own."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def _run_interrupted(nav):
    """run() to its KeyboardInterrupt; the time it raised."""
    try:
        nav.run("Walk into the kitchen and stop by the sink.")
    except KeyboardInterrupt:
        return time.monotonic()
    pytest.fail("run() returned without the interrupt")


def _check_after(raised, timeline, commands):
    time.sleep(0.5)
    assert _navigator_threads() == []
    calls = [c for c in timeline.calls if c[0] in ("robot", "sensor")]
    assert all(c[4] is not None for c in calls), "a call still running after run() raised"
    late = [c for c in calls if c[3] > raised]
    assert late == [], f"calls after run() raised: {late}"
    assert commands, "no command was sent"
    assert isinstance(commands[-1], Stop), f"last command: {commands[-1:]}"
    ordered = sorted(calls, key=lambda c: c[3])
    for a, b in itertools.pairwise(ordered):
        assert b[3] >= a[4] - 1e-4, f"{a[:3]} overlaps {b[:3]}"


FAKE_POINTS = [
    ("mid capture", 1),  # the panorama's capture (main thread)
    ("model call", 1),  # the initial reply's request
    ("stream delta", 2),  # the initial reply, before its action keys
    ("move start", 1),  # the early motion starting, the stream still open
    ("mid turn", 1),  # the early motion turning
    ("mid drive", 1),  # the early motion driving
    ("mid capture", 2),  # the look-ahead's capture (perception thread)
    ("stream tail", 1),  # the reply's remainder while the look-ahead runs
    ("mid tagging", 1),  # the panorama's tags beside the decision
    ("mid tagging", 2),  # the first frontal step's tags beside the decision
    ("stream delta", 12),  # the second reply
    ("mid drive", 2),  # the second early motion
    ("mid turn", 3),  # the third early motion
    ("model call", 4),  # the last reply's request (a Stop)
    ("mid tagging", 4),  # the last step's tags, beside its Stop decision
]


@pytest.mark.parametrize(("point", "n"), FAKE_POINTS)
def test_an_interrupt_at_each_point_of_a_streamed_episode_halts_everything(point, n):
    """SIGINT at a named point: everything ended, Stop last, nothing overlapped."""
    trigger = Trigger(point, n)
    nav, robot, timeline = _fakes(trigger)
    raised = _run_interrupted(nav)
    assert trigger.fired_at is not None
    assert trigger.fired_at <= raised
    _check_after(raised, timeline, [c for _, c in robot.commands])
    assert nav.done
    assert "interrupted (KeyboardInterrupt)" in nav.state.done_reason


@pytest.mark.parametrize("after", [1, 2])
def test_an_interrupt_between_steps_halts_and_stops(after):
    """SIGINT right after a step returned (inside run(), outside step()): halted, Stop last."""
    trigger = Trigger()
    nav, robot, timeline = _fakes(trigger)
    nav.after = after
    raised = _run_interrupted(nav)
    _check_after(raised, timeline, [c for _, c in robot.commands])


@pytest.mark.parametrize("n", [4, 9, 17, 26, 38, 51, 67, 83])
def test_an_interrupt_at_any_clock_reading_halts_everything(n):
    """SIGINT at the navigator's n-th clock reading (any thread, any stage): the same guarantees."""
    trigger = Trigger()
    clock = CountingClock(trigger, n)
    nav, robot, timeline = _fakes(trigger, clock=clock)
    raised = _run_interrupted(nav)
    assert trigger.fired_at is not None
    _check_after(raised, timeline, [c for _, c in robot.commands])


@pytest.mark.parametrize("point", ["mid tagging", "mid completion", "mid drive"])
def test_an_interrupt_without_streaming_and_with_inline_tags(point):
    """The plain path: tags inline under a deadline, the decision under a deadline, motion inline."""
    trigger = Trigger(point, 2)
    nav, robot, timeline = _fakes(trigger, tagging="inline", stream=False, tagging_timeout_s=5.0)
    raised = _run_interrupted(nav)
    _check_after(raised, timeline, [c for _, c in robot.commands])


# -- the Stretch adapter over a real-time stand-in ------------------------------------------


class RecordedStretch:
    """The StretchRobot as Sensor and Robot, each call on the timeline; request_stop passed on."""

    def __init__(self, robot, timeline, trigger):
        self.robot, self.timeline, self.trigger = robot, timeline, trigger
        self.commands = []

    def request_stop(self):
        self.robot.request_stop()

    def observe(self, yaws):
        entry = self.timeline.enter("sensor", f"{len(yaws)} views")
        try:
            return self.robot.observe(yaws)
        finally:
            Timeline.leave(entry)

    def execute(self, command):
        entry = self.timeline.enter("robot", type(command).__name__)
        self.commands.append(command)
        try:
            return self.robot.execute(command)
        finally:
            Timeline.leave(entry)

    def pose(self):
        entry = self.timeline.enter("robot", "pose")
        try:
            return self.robot.pose()
        finally:
            Timeline.leave(entry)


class TriggeredBody(RealTimeStretch):
    """Fires the trigger once the base has driven ``at_m``, or is turning, by watching pushes."""

    def __init__(self, trigger, **kwargs):
        super().__init__(**kwargs)
        self.trigger = trigger
        self.fired_at_m = None
        self.watching = True

    def start_watch(self, mode, value):
        def watch():
            while self.watching and self.trigger.fired_at is None:
                with self.lock:
                    self.advance()
                    driven, turned = self.base.forward.x, abs(self.base.turn.x)
                    panned = abs(self.head.pan.x)
                if (
                    (mode == "drive" and driven >= value)
                    or (mode == "turn" and turned >= value)
                    or (mode == "pan" and panned >= value)
                ):
                    self.fired_at_m = driven
                    self.trigger.fire()
                    return
                time.sleep(0.002)

        threading.Thread(target=watch, name="test-watch", daemon=True).start()


STRETCH_POINTS = [
    ("turn", 0.12, True),  # mid-turn of the third move (streamed, early)
    ("drive", 0.15, True),  # accelerating in the first drive
    ("drive", 0.6, True),  # at full speed in the first drive
    ("drive", 1.2, True),  # the second move's drive (after the look-ahead's head pans)
    ("pan", 0.3, True),  # a head pan of a capture
    ("drive", 0.5, False),  # the plain path: no streaming, motion in the step's thread
]


@pytest.mark.parametrize(("mode", "value", "stream"), STRETCH_POINTS)
def test_the_stretch_stops_within_its_braking_distance_after_an_interrupt(mode, value, stream):
    """StretchRobot over a real-time stand-in, streamed episode: after SIGINT mid-motion the
    base ends within braking distance of where it was, Stop last, nothing overlapped."""
    trigger = Trigger()
    # a panorama pans the head only; a brisk base (1 m/s, 2 m/s^2: 0.25 m braking)
    body = TriggeredBody(trigger, vel_m=1.0, accel_m=2.0, pan_limits_rad=(-3.5, 3.5))
    stretch = StretchRobot(body, camera(body), frame_rate_hz=15.0, timeout_s=20.0)
    timeline = Timeline()
    recorded = RecordedStretch(stretch, timeline, trigger)
    mllm = StreamingFake(SCRIPT, trigger)
    mllm.streaming = stream
    config = AgentConfig(obstacle_memory_steps=0, max_step_m=3.0)
    nav = Navigator(mllm, recorded, recorded, tagger=TimedTagger(timeline, trigger),
                    config=config, tagging="beside")  # fmt: skip
    body.start_watch(mode, value)
    try:
        raised = _run_interrupted(nav)
    finally:
        body.watching = False
    at_interrupt = body.fired_at_m
    assert at_interrupt is not None
    _check_after(raised, timeline, recorded.commands)
    deadline = time.monotonic() + 5.0
    while body.moving() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not body.moving()
    braking = stretch.braking_m()
    period = stretch.frame_period_s
    travelled = body.travelled_m() - at_interrupt
    assert travelled <= braking + 1.0 * (period + 0.05), (travelled, braking)
    # the last push the body received was the halt (zero increments), from the step's thread
    last = body.pushes[-1][2]
    assert ("translate", 0.0) in last
    assert ("rotate", 0.0) in last
    assert not [p for p in body.pushes if p[0] > raised]
