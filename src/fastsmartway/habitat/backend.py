"""The seam to habitat: a backend protocol with a handful of calls, in-process or over a bridge.

Everything else of the adapter (frames, discretisation, dense paths, episodes, errors) is pure
and lives in :mod:`fastsmartway.habitat.environment`; only a backend touches habitat-sim.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import subprocess
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from ..errors import SimulatorError

log = logging.getLogger("fastsmartway.habitat")

__all__ = ["BRIDGE_SCRIPT", "BridgeBackend", "HabitatBackend", "TopDownBackend",
           "in_process_backend"]  # fmt: skip

Vec3 = Sequence[float]
BRIDGE_SCRIPT = Path(__file__).with_name("bridge_server.py")
"""The standalone server a bridge runs under the other interpreter (ships in the package)."""

INSTALL_HINT = (
    "habitat-sim is not importable here: install a modern build with conda "
    "('conda install habitat-sim=0.3 withbullet headless -c conda-forge -c aihabitat'), or run "
    "VLN-CE's Python 3.8 environment as a bridge with --habitat-python /path/to/python3.8 "
    "(docs/habitat.md)"
)


@runtime_checkable
class HabitatBackend(Protocol):
    """What the adapter needs from habitat, in habitat's own frame (y up, forward -z,
    quaternions ``[x, y, z, w]``).

    ``render(yaws_deg)`` returns, for each yaw offset (degrees, CCW about +y from the agent's
    heading), an RGB ``(H, W, 3)`` uint8 array and a depth ``(H, W)`` float32 array in metres,
    flattened ``[rgb0, depth0, rgb1, depth1, ...]``; the agent's state is unchanged after it.
    ``try_step(start, end)`` is ``pathfinder.try_step``: where the agent ends up (sliding along
    the navmesh's edges). ``geodesic_distance`` is ``inf`` when unreachable.
    """

    def load_scene(self, scene_path: str, navmesh_path: str) -> None: ...

    def set_agent_state(self, position: Vec3, rotation: Sequence[float]) -> None: ...

    def get_agent_state(self) -> tuple[list[float], list[float]]: ...

    def render(self, yaws_deg: Sequence[float]) -> list[npt.NDArray[Any]]: ...

    def try_step(self, start: Vec3, end: Vec3) -> list[float]: ...

    def geodesic_distance(self, a: Vec3, b: Vec3) -> float: ...

    def close(self) -> None: ...


@runtime_checkable
class TopDownBackend(Protocol):
    """A backend that can also show the navmesh from above (optional: a backend without it
    runs episodes as well; their maps then have no navigable area).

    ``topdown_view(meters_per_pixel, height)`` is habitat's ``pathfinder.get_topdown_view``
    (a bool ``(rows, cols)`` grid, rows along +z, columns along +x, starting at the navmesh
    bounds' lower corner) with ``pathfinder.get_bounds()`` as ``[[x, y, z], [x, y, z]]``.
    """

    def topdown_view(
        self, meters_per_pixel: float, height: float
    ) -> tuple[npt.NDArray[np.bool_], list[list[float]]]: ...


def in_process_backend(**sensors: Any) -> HabitatBackend:
    """habitat-sim in this interpreter (a modern build: 0.2.5+ / 0.3.x from conda).

    Raises:
        SimulatorError: habitat-sim is not importable (the message says how to install it).
    """
    try:
        import habitat_sim  # noqa: F401
    except ImportError as err:
        raise SimulatorError(INSTALL_HINT) from err
    from .bridge_server import HabitatSimBackend

    backend: HabitatBackend = HabitatSimBackend(**sensors)  # type: ignore[no-untyped-call]
    return backend


_SECRET_WORDS = ("KEY", "TOKEN", "SECRET", "PASSWORD", "CREDENTIAL")
_ARRAY_DTYPES = frozenset(
    {"float32", "float64", "uint8", "uint16", "int16", "int32", "int64", "bool"}
)
STDERR_TAIL_BYTES = 64 * 1024
"""How much of the bridge child's stderr is kept (its last bytes) for the error messages."""
MAX_HEADER_BYTES = 64 * 1024
"""The longest protocol line the adapter reads from the bridge."""
MAX_ARRAY_BYTES = 512 * 1024 * 1024
"""The most array bytes one answer may announce."""


def child_environment(environ: dict[str, str] | None = None) -> dict[str, str]:
    """The bridge's environment: this one's, without secrets (API keys, tokens, passwords:
    the habitat child needs none of them)."""
    source = dict(os.environ if environ is None else environ)
    return {
        k: v
        for k, v in source.items()
        if not any(word in k.upper() for word in _SECRET_WORDS)
        and not k.upper().startswith(("OPENAI_", "AZURE_OPENAI_"))
    }


class BridgeBackend:
    """habitat-sim in another interpreter, driven over a private pipe (``bridge_server.py``:
    the child keeps the protocol on copies of its stdin and stdout and points its fd 1 at
    stderr, so nothing else it prints can shift a reply).

    A bridge that failed once (died, timed out, broke the protocol) is killed and marked
    ``failed``; it is never used again (:class:`~fastsmartway.habitat.HabitatFactory` makes a
    fresh one for the next episode).

    Args:
        python: the interpreter that can ``import habitat_sim`` (VLN-CE's Python 3.8).
        depth_px, rgb_px, hfov_deg, height_m: the sensors.
        backend: ``"module:Class"`` to serve instead of habitat-sim (the tests' stand-in).
        env: the server's environment (by default this one's), secrets removed.
        timeout_s: the longest wait for one answer; ``load_timeout_s`` for a scene load.

    Raises:
        SimulatorError: the interpreter cannot be started; later, on any call, when the
            server reports an error, breaks the protocol, times out or dies (its last stderr
            lines in the message).
    """

    def __init__(
        self,
        python: str | os.PathLike[str],
        *,
        depth_px: int = 256,
        rgb_px: int = 224,
        hfov_deg: float = 90.0,
        height_m: float = 1.25,
        backend: str | None = None,
        env: dict[str, str] | None = None,
        timeout_s: float = 60.0,
        load_timeout_s: float = 600.0,
    ) -> None:
        command = [
            os.fspath(python), str(BRIDGE_SCRIPT), "--depth", str(depth_px), "--rgb",
            str(rgb_px), "--hfov", str(hfov_deg), "--height", str(height_m),
        ]  # fmt: skip
        if backend:
            command += ["--backend", backend]
        self.python = os.fspath(python)
        self.timeout_s: float = float(timeout_s)
        self.load_timeout_s: float = float(load_timeout_s)
        self.failed = False
        try:
            self._process = subprocess.Popen(
                command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                env=child_environment(env),
            )  # fmt: skip
        except OSError as err:
            raise SimulatorError(
                f"--habitat-python {os.fspath(python)!r}: cannot start it ({err}); expected an "
                "interpreter that can import habitat_sim"
            ) from err
        self._stderr = bytearray()  # its last STDERR_TAIL_BYTES
        self._lock = threading.Lock()
        self._timed_out = False
        self._drainer = threading.Thread(target=self._drain, daemon=True)
        self._drainer.start()

    @property
    def alive(self) -> bool:
        """Usable: running and never failed."""
        return not self.failed and self._process.poll() is None

    def _drain(self) -> None:
        """Read the child's stderr as it comes, keeping only its last ``STDERR_TAIL_BYTES`` (a
        child that writes megabytes cannot grow this process, nor every record's message)."""
        stream = self._process.stderr
        assert stream is not None
        with contextlib.suppress(OSError, ValueError):
            while chunk := stream.read1(65536):  # type: ignore[attr-defined]
                self._stderr += chunk
                del self._stderr[:-STDERR_TAIL_BYTES]

    def stderr_tail(self) -> str:
        """The last lines of the child's stderr: at most 5 lines and 2,000 characters."""
        text = bytes(self._stderr).decode("utf-8", "replace")
        lines = [line.rstrip() for line in text.splitlines() if line.strip()][-5:]
        tail = " | ".join(lines)
        return tail if len(tail) <= 2000 else "..." + tail[-1997:]

    def _fail(self, call: str, what: str) -> SimulatorError:
        """Kill the bridge (it is never reused) and say why."""
        self.failed = True
        if self._process.poll() is None:
            self._process.kill()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self._process.wait(timeout=5)
        self._release()  # its pipes are closed now, not whenever it is collected
        tail = self.stderr_tail() or "no output"
        return SimulatorError(f"the habitat bridge ({self.python}) {what} during {call}: {tail}")

    def _died(self, call: str) -> SimulatorError:
        if self._timed_out:
            timeout = self.load_timeout_s if call == "load_scene" else self.timeout_s
            return self._fail(call, f"gave no answer within {timeout:g} s")
        with contextlib.suppress(subprocess.TimeoutExpired):
            self._process.wait(timeout=1)  # a pipe that closed may be a moment ahead of the exit
        code = self._process.poll()
        return self._fail(call, "died" + ("" if code is None else f" (exit status {code})"))

    def _kill_for_timeout(self) -> None:
        self._timed_out = True
        with contextlib.suppress(OSError):
            self._process.kill()

    def _call(self, call: str, *args: Any) -> tuple[Any, list[npt.NDArray[Any]]]:
        if self.failed:
            raise SimulatorError(f"the habitat bridge ({self.python}) failed before; not reused")
        timeout = self.load_timeout_s if call == "load_scene" else self.timeout_s
        with self._lock:
            watchdog = threading.Timer(timeout, self._kill_for_timeout)
            watchdog.daemon = True
            watchdog.start()
            try:
                header, arrays = self._exchange(call, args)
            finally:
                watchdog.cancel()
        if "error" in header:
            kind, message = str(header["error"])[:100], str(header.get("message", ""))[:2000]
            raise SimulatorError(f"habitat {call}: {kind}: {message}")
        return header.get("ok"), arrays

    def _exchange(self, call: str, args: Sequence[Any]) -> tuple[dict[str, Any], list[Any]]:
        stdin, stdout = self._process.stdin, self._process.stdout
        assert stdin is not None
        assert stdout is not None
        try:
            stdin.write((json.dumps({"call": call, "args": list(args)}) + "\n").encode())
            stdin.flush()
            line = stdout.readline(MAX_HEADER_BYTES + 1)
        except (BrokenPipeError, OSError, ValueError) as err:
            raise self._died(call) from err
        if not line or self._timed_out:  # a line cut short by the watchdog is no answer
            raise self._died(call)
        header = _header(line)
        if isinstance(header, str):
            raise self._fail(call, f"broke the protocol ({header})")
        arrays = []
        for dtype, shape in header.get("arrays", []):
            kind = np.dtype(dtype).newbyteorder("<")
            size = math.prod(shape) * kind.itemsize
            try:
                data = stdout.read(size)
            except (OSError, ValueError) as err:
                raise self._died(call) from err
            if len(data) != size or self._timed_out:
                raise self._died(call)
            try:
                array = np.frombuffer(data, dtype=kind).reshape(shape).astype(np.dtype(dtype))
            except (ValueError, TypeError) as err:  # checked in _header; any miss is the same
                raise self._fail(call, f"broke the protocol ({err})") from err
            arrays.append(array)
        return header, arrays

    def load_scene(self, scene_path: str, navmesh_path: str) -> None:
        self._call("load_scene", scene_path, navmesh_path)

    def set_agent_state(self, position: Vec3, rotation: Sequence[float]) -> None:
        self._call("set_agent_state", [float(c) for c in position], [float(c) for c in rotation])

    def get_agent_state(self) -> tuple[list[float], list[float]]:
        result, _ = self._call("get_agent_state")
        return list(result[0]), list(result[1])

    def render(self, yaws_deg: Sequence[float]) -> list[npt.NDArray[Any]]:
        _, arrays = self._call("render", [float(y) for y in yaws_deg])
        return arrays

    def try_step(self, start: Vec3, end: Vec3) -> list[float]:
        result, _ = self._call("try_step", [float(c) for c in start], [float(c) for c in end])
        return [float(c) for c in result]

    def geodesic_distance(self, a: Vec3, b: Vec3) -> float:
        result, _ = self._call("geodesic_distance", [float(c) for c in a], [float(c) for c in b])
        return float(result)

    def topdown_view(
        self, meters_per_pixel: float, height: float
    ) -> tuple[npt.NDArray[np.bool_], list[list[float]]]:
        result, arrays = self._call("topdown_view", float(meters_per_pixel), float(height))
        if len(arrays) != 1 or arrays[0].ndim != 2 or not isinstance(result, list):
            raise self._fail(
                "topdown_view", "broke the protocol (expected one 2-D grid and bounds)"
            )
        return arrays[0].astype(bool), [[float(c) for c in corner] for corner in result]

    def close(self) -> None:
        """End the bridge's process and close its pipes, within about 15 s whatever it does;
        never raises (what goes wrong is logged)."""
        try:
            self._close()
        except Exception as err:  # closing must not mask the error that led to it
            log.warning("the habitat bridge (%s) did not close cleanly: %s: %s", self.python,
                        type(err).__name__, err)  # fmt: skip

    def _close(self) -> None:
        if self.alive:
            previous, self.timeout_s = self.timeout_s, min(self.timeout_s, 5.0)
            with contextlib.suppress(Exception):  # a dead or broken bridge: nothing to close
                self._call("close")
            self.timeout_s = previous
        if self._process.poll() is None:
            try:
                self._process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()
        self._release()

    def _release(self) -> None:
        """Close the pipes of an ended process (stderr once its reader has drained it)."""
        process = self._process
        for stream in (process.stdin, process.stdout):
            if stream is not None:
                with contextlib.suppress(OSError):
                    stream.close()
        self._drainer.join(timeout=5)
        if process.stderr is not None:
            with contextlib.suppress(OSError):
                process.stderr.close()

    def __del__(self) -> None:  # a forgotten bridge must not outlive its adapter
        process = getattr(self, "_process", None)
        if process is not None:
            if process.poll() is None:
                process.kill()
                process.wait()
            self._release()


def _header(line: bytes) -> dict[str, Any] | str:
    """A protocol line as its header, or what is wrong with it: not one JSON object, an array
    of a dtype outside the whitelist, a bad shape, or more bytes than the limit."""
    if len(line) > MAX_HEADER_BYTES or not line.endswith(b"\n"):
        return f"a line over {MAX_HEADER_BYTES} bytes"
    try:
        header = json.loads(line)
    except (ValueError, RecursionError):
        return f"not JSON: {line[:80]!r}"
    if not isinstance(header, dict):
        return f"not a header object: {line[:80]!r}"
    arrays = header.get("arrays", [])
    if not isinstance(arrays, list):
        return f"arrays: not a list: {arrays!r:.80}"
    total = 0
    for item in arrays:
        if not (isinstance(item, list) and len(item) == 2 and item[0] in _ARRAY_DTYPES):
            return f"an array not of an allowed dtype: {item!r:.80}"
        shape = item[1]
        if (
            not isinstance(shape, list)
            or len(shape) > 4
            or not all(
                isinstance(n, int) and not isinstance(n, bool) and 0 <= n <= MAX_ARRAY_BYTES
                for n in shape
            )
        ):
            return f"a bad array shape: {shape!r:.80}"
        total += math.prod(shape) * np.dtype(item[0]).itemsize  # exact: Python integers
        if total > MAX_ARRAY_BYTES:
            return f"arrays over {MAX_ARRAY_BYTES} bytes"
    return header


def default_python() -> str:
    """This interpreter (for a bridge to a stand-in, or habitat installed here)."""
    return sys.executable
