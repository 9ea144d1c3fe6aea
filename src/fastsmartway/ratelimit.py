"""One rate limiter for every worker of an evaluation (``docs/evaluation.md``, "Rate limits
shared by the workers").

A provider limits requests and tokens per minute per key, not per worker: eight workers that
each honour ``Retry-After`` on their own stampede, retry in step and run out of retries. The
:class:`RateLimiter` keeps one budget in a :class:`~fastsmartway.coordination.SharedState` that
every worker reaches, and every client asks it before each request:

- an optional ``tpm``/``rpm`` budget: token buckets that refill continuously (``BURST_S``, ten
  seconds' worth, at most), debited before a request by its estimate (prompt estimate plus ``max_tokens``, as
  providers count it) and settled by the usage the reply reports;
- ``Retry-After`` on a 429 (or 5xx) pauses every worker until then, not only the one that got it;
- ``x-ratelimit-remaining-requests``/``-tokens`` with ``x-ratelimit-reset-requests``/``-tokens``
  (OpenAI's and Azure's headers): a budget the server says is spent pauses every worker until
  its reset, and the remaining tokens lower the shared bucket; without ``tpm``, the server's
  ``x-ratelimit-limit-tokens`` sets the bucket up after the first reply.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Mapping
from typing import Any

from . import _checks
from .coordination import LocalState, SharedState

__all__ = ["RateLimiter", "reset_seconds"]

BURST_S = 10.0
"""The budget's bucket holds this many seconds' worth: providers enforce a minute's limit over
shorter periods (OpenAI: "quantized"), so a minute's tokens are never sent at once."""

_DURATION = re.compile(r"(\d+(?:\.\d+)?)(ms|h|m|s)")


def reset_seconds(value: str | None) -> float | None:
    """Seconds of an ``x-ratelimit-reset-*`` header (``"1s"``, ``"6m0s"``, ``"120ms"``,
    ``"1h2m3.5s"``, or a bare number of seconds); None when absent or unreadable."""
    if value is None:
        return None
    text = value.strip()
    try:
        seconds = float(text)
    except ValueError:
        parts = _DURATION.findall(text)
        if not parts or "".join(n + u for n, u in parts) != text:
            return None
        scale = {"ms": 0.001, "s": 1.0, "m": 60.0, "h": 3600.0}
        seconds = sum(float(n) * scale[u] for n, u in parts)
    return seconds if math.isfinite(seconds) and seconds >= 0 else None


def _count(value: str | None) -> float | None:
    try:
        number = float(value) if value is not None else None
    except ValueError:
        return None
    return number if number is not None and math.isfinite(number) and number >= 0 else None


def _refill_wait(headers: Mapping[str, str], remaining: float, needed: float) -> float:
    """Seconds until a request of ``needed`` tokens fits again: at the refill rate of the limit
    the server names (``x-ratelimit-limit-tokens`` a minute, as OpenAI's bucket refills), else
    until the budget's reset (``x-ratelimit-reset-tokens``), else a second."""
    limit = _count(headers.get("x-ratelimit-limit-tokens"))
    if limit:
        return (needed - remaining) * 60.0 / limit
    return reset_seconds(headers.get("x-ratelimit-reset-tokens")) or 1.0


class RateLimiter:
    """The shared request and token budget of every client of an evaluation.

    Args:
        tpm, rpm: tokens and requests per minute to stay under (None: only what the server's
            headers say).
        state: where the budget lives (:func:`~fastsmartway.coordination.state_for`; by default
            in this process).
        max_wait_s: the longest pause one header may ask for (a wrong header cannot stall a
            run for hours).
        clock, sleep: wall time and the wait (tests inject fakes); wall time, because workers
            in other processes and on other hosts share the pause deadline.
    """

    def __init__(
        self,
        tpm: int | None = None,
        rpm: int | None = None,
        *,
        state: SharedState | None = None,
        max_wait_s: float = 120.0,
        clock: Callable[[], float] = time.time,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        for name, value in (("tpm", tpm), ("rpm", rpm)):
            if value is not None:
                _checks.integer(name, value, 1)
        self.tpm, self.rpm = tpm, rpm
        self.max_wait_s = _checks.positive("max_wait_s", max_wait_s)
        self._clock, self._sleep = clock, sleep
        initial = {"limit": float(tpm or 0), "tokens": float(tpm or 0) * BURST_S / 60.0,
                   "requests": max(1.0, float(rpm or 0) * BURST_S / 60.0), "at": clock(),
                   "blocked_until": 0.0, "dearest": 0.0, "waited_s": 0.0, "pauses": 0}  # fmt: skip
        self._state: SharedState = LocalState(initial) if state is None else state
        if state is not None:
            with state.held() as live:
                live.update(initial)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_clock"], state["_sleep"] = time.time, time.sleep  # fakes stay with the tests
        return state

    def _refill(self, live: dict[str, Any], now: float) -> None:
        elapsed = max(0.0, now - live["at"])
        live["at"] = now
        if live["limit"]:
            tpm = live["limit"]
            live["tokens"] = min(tpm * BURST_S / 60.0, live["tokens"] + elapsed * tpm / 60.0)
        if self.rpm:
            live["requests"] = min(max(1.0, self.rpm * BURST_S / 60.0),
                                   live["requests"] + elapsed * self.rpm / 60.0)  # fmt: skip

    def _wait_for(self, live: dict[str, Any], tokens: float, now: float) -> float:
        """Seconds until a request of ``tokens`` may go (0: now)."""
        wait = live["blocked_until"] - now
        if live["limit"]:
            need = min(tokens, live["limit"] * BURST_S / 60.0)  # a request over the burst waits
            # for a full one
            if live["tokens"] < need:
                wait = max(wait, (need - live["tokens"]) * 60.0 / live["limit"])
        if self.rpm and live["requests"] < 1.0:
            wait = max(wait, (1.0 - live["requests"]) * 60.0 / self.rpm)
        return wait if wait > 1e-6 else 0.0

    def acquire(self, tokens: int) -> float:
        """Wait until a request of about ``tokens`` tokens fits every budget, then debit it;
        returns the seconds waited."""
        waited = 0.0
        while True:
            with self._state.held() as live:
                now = self._clock()
                self._refill(live, now)
                wait = self._wait_for(live, float(tokens), now)
                if wait <= 0.0:
                    live["tokens"] -= tokens if live["limit"] else 0
                    live["requests"] -= 1.0 if self.rpm else 0.0
                    live["dearest"] = max(live["dearest"], float(tokens))
                    if waited:
                        live["waited_s"] += waited
                        live["pauses"] += 1
                    return waited
            step = min(max(wait, 0.001), 1.0)  # again at least every second (a pause may be
            # lifted), and at least a millisecond on (a rounding remainder must not spin)
            self._sleep(step)
            waited += step

    def settle(self, reserved: int, used: int | None) -> None:
        """A request debited at ``reserved`` tokens used ``used`` (None: unknown, kept); the
        largest request seen is what the server's remaining tokens must cover."""
        if used is None:
            return
        with self._state.held() as live:
            live["dearest"] = max(live["dearest"], float(used))
            if live["limit"]:
                live["tokens"] = min(live["limit"] * BURST_S / 60.0,
                                     live["tokens"] + reserved - used)  # fmt: skip

    def observe(self, status: int, headers: Mapping[str, str]) -> None:
        """What a response says of the budget: a 429's (or 5xx's) ``Retry-After`` pauses every
        worker; the ``x-ratelimit-*`` headers pause them until a spent budget resets and lower
        the token bucket to what the server says remains."""
        from .wire import retry_after

        now = self._clock()
        pause: float | None = None
        if status == 429 or status >= 500:
            pause = retry_after(headers.get("retry-after"), now)
            if pause is None and status == 429:
                resets = [reset_seconds(headers.get(f"x-ratelimit-reset-{k}"))
                          for k in ("tokens", "requests")]  # fmt: skip
                pause = max([r for r in resets if r is not None], default=1.0)
        remaining_requests = _count(headers.get("x-ratelimit-remaining-requests"))
        remaining_tokens = _count(headers.get("x-ratelimit-remaining-tokens"))
        with self._state.held() as live:
            if remaining_requests is not None and remaining_requests < 1:
                pause = max(pause or 0.0, reset_seconds(headers.get(
                    "x-ratelimit-reset-requests")) or 1.0)  # fmt: skip
            limit = _count(headers.get("x-ratelimit-limit-tokens"))
            if limit and not live["limit"]:  # the server's own tokens a minute: a bucket from now
                live["limit"] = min(limit, float(self.tpm or limit))
                live["tokens"] = live["limit"] * BURST_S / 60.0
            if remaining_tokens is not None:
                if live["limit"]:
                    live["tokens"] = min(live["tokens"], remaining_tokens)
                elif remaining_tokens < live["dearest"]:  # the next request would not fit
                    pause = max(pause or 0.0, _refill_wait(headers, remaining_tokens,
                                                           live["dearest"]))  # fmt: skip
            if pause is not None and pause > 0:
                live["blocked_until"] = max(live["blocked_until"],
                                            now + min(pause, self.max_wait_s))  # fmt: skip

    @property
    def waited(self) -> tuple[float, int]:
        """Seconds every worker waited in all, and how many requests waited."""
        with self._state.held() as live:
            return float(live["waited_s"]), int(live["pauses"])

    def close(self) -> None:
        self._state.close()
