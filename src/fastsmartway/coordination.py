"""State that every worker of an evaluation shares: the spending cap's counters and the rate
limiter's budget (``docs/evaluation.md``, "Shared by every worker").

A :class:`SharedState` is a small dict read and written whole under one lock. Where it lives
follows the executor: in this process for threads (:class:`LocalState`), in a ``multiprocessing``
manager reached over a local socket for a process pool (:class:`ManagerState`), and in Dask's own
coordination primitives, a ``distributed.Lock`` and a ``distributed.Variable``, when the
executor is a Dask client's (:class:`DaskState`), so that workers on other hosts are held too.
"""

from __future__ import annotations

import contextlib
import threading
import uuid
from collections.abc import Iterator
from typing import Any, Protocol, runtime_checkable

__all__ = ["DaskState", "LocalState", "ManagerState", "SharedState", "dask_client_of", "state_for"]


@runtime_checkable
class SharedState(Protocol):
    """A dict every holder sees the same: :meth:`held` yields it under the lock, and what the
    block leaves in it is what the next holder gets."""

    def held(self) -> contextlib.AbstractContextManager[dict[str, Any]]: ...

    def close(self) -> None: ...


class LocalState:
    """In this process, for threads; it refuses to be pickled (a copy would share nothing)."""

    def __init__(self, initial: dict[str, Any]) -> None:
        self._data = dict(initial)
        self._lock = threading.Lock()

    @contextlib.contextmanager
    def held(self) -> Iterator[dict[str, Any]]:
        with self._lock:
            yield self._data

    def close(self) -> None:
        """Nothing to end."""

    def __getstate__(self) -> dict[str, Any]:
        raise TypeError("a thread pool's shared state does not cross processes")


class ManagerState:
    """In a ``multiprocessing`` manager (its own process, reached over a local socket), for a
    process pool on this machine; the proxies pickle, so every worker reaches the same dict."""

    def __init__(self, initial: dict[str, Any]) -> None:
        import multiprocessing

        self._manager: Any = multiprocessing.Manager()
        self._data: Any = self._manager.dict(initial)
        self._lock: Any = self._manager.Lock()

    @contextlib.contextmanager
    def held(self) -> Iterator[dict[str, Any]]:
        with self._lock:
            data = dict(self._data)
            yield data
            self._data.clear()
            self._data.update(data)

    def close(self) -> None:
        if self._manager is not None:
            self._manager.shutdown()
            self._manager = None

    def __getstate__(self) -> dict[str, Any]:
        return {"_manager": None, "_data": self._data, "_lock": self._lock}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)


class DaskState:
    """In the Dask cluster's scheduler: a ``distributed.Lock`` and a ``distributed.Variable`` of
    one unique name. It pickles as that name; in a worker the primitives find the worker's
    client themselves, so a worker on any host holds the same lock and reads the same dict."""

    def __init__(self, initial: dict[str, Any], client: Any) -> None:
        self.name = f"fastsmartway-{uuid.uuid4().hex}"
        self._client: Any = client
        self._variable().set(dict(initial))

    def _variable(self) -> Any:
        from distributed import Variable

        return Variable(self.name, client=self._client)  # type: ignore[no-untyped-call]

    @contextlib.contextmanager
    def held(self) -> Iterator[dict[str, Any]]:
        from distributed import Lock  # it finds this process's client (a worker's, or ours)

        with Lock(self.name):  # type: ignore[no-untyped-call]
            variable = self._variable()
            data = dict(variable.get())
            yield data
            variable.set(data)

    def close(self) -> None:
        if self._client is not None:
            with contextlib.suppress(Exception):  # the cluster may be gone first: nothing kept
                self._variable().delete()

    def __getstate__(self) -> dict[str, Any]:
        return {"name": self.name, "_client": None}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)


def dask_client_of(executor: Any) -> Any:
    """The Dask client behind ``executor`` (``distributed.Client.get_executor()`` keeps it as
    ``_client``), or None for any other executor."""
    if type(executor).__module__.split(".")[0] != "distributed":
        return None
    return getattr(executor, "_client", None)


def state_for(executor: Any, initial: dict[str, Any]) -> SharedState:
    """The shared state that reaches every worker of ``executor``: local for a thread pool,
    Dask's primitives for a Dask client's executor, a manager for any other (a process pool)."""
    import concurrent.futures

    if isinstance(executor, concurrent.futures.ThreadPoolExecutor):
        return LocalState(initial)
    client = dask_client_of(executor)
    if client is not None:
        return DaskState(initial, client)
    return ManagerState(initial)
