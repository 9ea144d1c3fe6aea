"""The one owner of the robot and its sensor during an episode (``docs/navigator.md``, "One owner
of the robot").

Every robot command and every sensor call of the navigator goes through one :class:`Hardware`:
calls run one at a time (a Stretch's camera pans the head: a sensor call moves the robot too), so
no two of them overlap, from whichever thread they come (the step's, the early motion's, the
look-ahead's). :meth:`Hardware.halt` ends the episode's use of the robot: it refuses every later
call, asks the call in progress to stop (:class:`~fastsmartway.Interruptible`), waits for it
within a bound, and sends Stop, which is therefore the last command the robot receives.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from .asking import error_text
from .camera import View
from .errors import NavigationError
from .protocols import Command, Interruptible, MotionResult, Robot, Sensor, Stop

__all__ = ["Hardware", "HardwareClosedError"]


class HardwareClosedError(NavigationError):
    """A robot or sensor call was offered after the episode halted the robot; it was not made."""


class Hardware:
    """Serialises the navigator's calls to ``robot`` and ``sensor`` and halts them once.

    Args:
        robot, sensor: the injected parts.
        halt_join_s: how long :meth:`halt` waits for the call in progress to return after the
            stop request, before it sends Stop anyway (and says so).
    """

    def __init__(self, robot: Robot, sensor: Sensor, *, halt_join_s: float = 2.0) -> None:
        self.robot, self.sensor = robot, sensor
        self.halt_join_s = halt_join_s
        self._call = threading.Lock()  # held for the length of each robot or sensor call
        self._state = threading.Lock()  # guards the fields below
        self._halted = False
        self._running: str | None = None
        self._stopped_last = False  # the last command sent was a Stop that returned

    def open(self) -> None:
        """A new episode: calls are accepted again."""
        with self._state:
            self._halted = False

    def observe(self, yaws_deg: Sequence[float]) -> list[View]:
        """``sensor.observe(yaws_deg)``, alone.

        Raises:
            HardwareClosedError: the episode has halted the robot.
        """
        views: list[View] = self._alone("observe", self.sensor.observe, list(yaws_deg))
        return views

    def execute(self, command: Command) -> MotionResult:
        """``robot.execute(command)``, alone.

        Raises:
            HardwareClosedError: the episode has halted the robot.
        """
        result: MotionResult = self._alone("execute", self.robot.execute, command)
        return result

    def pose(self) -> Any:
        """``robot.pose()`` (a :class:`~fastsmartway.PoseReporter`), alone.

        Raises:
            HardwareClosedError: the episode has halted the robot.
        """
        return self._alone("pose", lambda _: self.robot.pose(), None)  # type: ignore[attr-defined]

    def _alone(self, what: str, call: Callable[[Any], Any], argument: Any) -> Any:
        with self._state:
            if self._halted:
                raise HardwareClosedError(f"{what}() refused: the episode has halted the robot")
        with self._call:
            with self._state:
                if self._halted:
                    raise HardwareClosedError(f"{what}() refused: the episode has halted the robot")
                self._running = what
                if what != "pose":  # a Move, or a capture that may pan the head
                    self._stopped_last = False
            try:
                result = call(argument)
            finally:
                with self._state:
                    self._running = None
            if what == "execute" and isinstance(argument, Stop):
                with self._state:
                    self._stopped_last = True
            return result

    def halt(self, notes: list[str]) -> None:
        """Refuse every later call, ask the call in progress to stop, wait for it (at most
        ``halt_join_s``), then send Stop (unless the robot's last command already was a Stop
        that returned). Never raises: each problem becomes a note."""
        with self._state:
            self._halted = True
            running = self._running
        if running is not None and isinstance(self.robot, Interruptible):
            try:
                self.robot.request_stop()
            except Exception as err:  # the wait below still bounds the halt
                notes.append(f"the robot's request_stop() failed: {error_text(err)}")
        got = False
        start = time.monotonic()
        try:
            got = self._call.acquire(timeout=self.halt_join_s)
            if not got:
                notes.append(
                    f"the robot's {running or 'call'}() did not return within "
                    f"{self.halt_join_s:g} s of the stop request; Stop was sent beside it"
                )
            elif running is not None:
                waited = time.monotonic() - start
                notes.append(f"the {running}() in progress returned {waited:.2f} s after the halt")
        finally:  # an interrupt during the wait must not keep Stop from going out
            try:
                if not (got and self._stopped_last):
                    self.robot.execute(Stop())
                    self._stopped_last = True
            except Exception as err:  # noted: the episode is over already
                notes.append(f"sending Stop also failed: {error_text(err)}")
            finally:
                if got:
                    self._call.release()
