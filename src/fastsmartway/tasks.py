"""Background work with an owner: a :class:`TaskScope` starts threads and does not end until
every thread it started has ended, or a bounded join expired and says which did not.

Trio's nurseries are the model (``docs/navigator.md``, "Background work"): the navigator opens one
scope per episode; the early motion, the look-ahead perception, the tagger and a decision call
under a deadline all run in it; on every exit of the episode (its end, an exception, an
interrupt) the scope is cancelled, refuses new work and joins what it started. Python cannot stop
a thread from outside: a task checks :attr:`TaskScope.cancelled` where it can, and a call that
never returns is reported as a straggler, never silently left behind.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any, Generic, TypeVar

__all__ = ["ScopeClosedError", "Task", "TaskScope"]

T = TypeVar("T")


class ScopeClosedError(RuntimeError):
    """New work was offered to a scope that is closing: the episode it belongs to has ended."""


class Task(Generic[T]):
    """One function running in its own thread of a :class:`TaskScope`; its value or exception
    is kept for :meth:`result`."""

    def __init__(self, name: str, fn: Callable[..., T], args: tuple[Any, ...]) -> None:
        self.name = name
        self._fn, self._args = fn, args
        self._finished = threading.Event()
        self._value: T | None = None
        self._error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, name=name, daemon=True)

    def _run(self) -> None:
        try:
            self._value = self._fn(*self._args)
        except BaseException as err:  # kept for result(), raised in the caller's thread there
            self._error = err
        finally:
            self._finished.set()

    def done(self) -> bool:
        """Whether the function has returned or raised."""
        return self._finished.is_set()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Wait at most ``timeout_s`` seconds (None: without limit); whether it has ended."""
        return self._finished.wait(timeout_s)

    def result(self, timeout_s: float | None = None) -> T:
        """The function's value, or its exception raised here.

        Raises:
            TimeoutError: the task has not ended within ``timeout_s`` seconds.
        """
        if not self._finished.wait(timeout_s):
            raise TimeoutError(f"{self.name} has not ended within {timeout_s:g} s")
        if self._error is not None:
            raise self._error
        return self._value  # type: ignore[return-value]


class TaskScope:
    """Owns the threads started through it.

    ``start()`` runs a function in a new daemon thread named ``name`` and returns its
    :class:`Task`; ``cancel()`` sets :attr:`cancelled`, which tasks poll; ``close()`` cancels,
    refuses new work from then on and joins every task within a bound; call ``close()`` in a
    ``finally``.
    """

    def __init__(self, name: str = "scope") -> None:
        self.name = name
        self.cancelled = threading.Event()
        self._lock = threading.Lock()
        self._tasks: list[Task[Any]] = []
        self._closing = False

    def start(self, name: str, fn: Callable[..., T], *args: Any) -> Task[T]:
        """Run ``fn(*args)`` in a thread of this scope.

        Raises:
            ScopeClosedError: the scope is closing or cancelled (its episode has ended).
        """
        task: Task[T] = Task(name, fn, args)
        with self._lock:
            if self._closing or self.cancelled.is_set():
                raise ScopeClosedError(f"{self.name} is closing: {name} was not started")
            self._tasks = [t for t in self._tasks if not t.done()]
            self._tasks.append(task)
            task.thread.start()
        return task

    def cancel(self) -> None:
        """Ask every task to end (they poll :attr:`cancelled`) and refuse new ones."""
        self.cancelled.set()

    def close(self, join_s: float) -> list[str]:
        """Cancel, refuse new work, and join every task within ``join_s`` seconds in all.
        Returns the names of the tasks still running after that (their threads are daemons:
        each ends when its call returns, and nothing reads what it returns)."""
        with self._lock:
            self._closing = True
            tasks = list(self._tasks)
        self.cancelled.set()
        deadline = time.monotonic() + max(0.0, join_s)
        me = threading.current_thread()
        for task in tasks:
            if task.thread is not me:
                left = None if math.isinf(join_s) else max(0.0, deadline - time.monotonic())
                task.thread.join(left)
        return [t.name for t in tasks if t.thread.is_alive() and t.thread is not me]
