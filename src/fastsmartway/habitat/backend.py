"""The seam to habitat: a backend protocol with a handful of calls, in-process or over a bridge.

Everything else of the adapter (frames, discretisation, dense paths, episodes, errors) is pure
and lives in :mod:`fastsmartway.habitat.environment`; only a backend touches habitat-sim.
"""

from __future__ import annotations

import contextlib
import json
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

__all__ = ["BRIDGE_SCRIPT", "BridgeBackend", "HabitatBackend", "in_process_backend"]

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


class BridgeBackend:
    """habitat-sim in another interpreter, driven over stdin/stdout (``bridge_server.py``).

    Args:
        python: the interpreter that can ``import habitat_sim`` (VLN-CE's Python 3.8).
        depth_px, rgb_px, hfov_deg, height_m: the sensors.
        backend: ``"module:Class"`` to serve instead of habitat-sim (the tests' stand-in).
        env: the server's environment (by default this one's).

    Raises:
        SimulatorError: the interpreter cannot be started; later, on any call, when the
            server reports an error or dies (its last stderr lines in the message).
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
    ) -> None:
        command = [
            os.fspath(python), str(BRIDGE_SCRIPT), "--depth", str(depth_px), "--rgb",
            str(rgb_px), "--hfov", str(hfov_deg), "--height", str(height_m),
        ]  # fmt: skip
        if backend:
            command += ["--backend", backend]
        try:
            self._process = subprocess.Popen(
                command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                env=env,
            )  # fmt: skip
        except OSError as err:
            raise SimulatorError(
                f"--habitat-python {os.fspath(python)!r}: cannot start it ({err}); expected an "
                "interpreter that can import habitat_sim"
            ) from err
        self._stderr: list[str] = []
        self._lock = threading.Lock()
        self._drainer = threading.Thread(target=self._drain, daemon=True)
        self._drainer.start()
        self.python = os.fspath(python)

    def _drain(self) -> None:
        assert self._process.stderr is not None
        for line in self._process.stderr:
            self._stderr = ([*self._stderr, line.decode("utf-8", "replace").rstrip()])[-20:]

    def _died(self, call: str) -> SimulatorError:
        code = self._process.poll()
        tail = " | ".join(self._stderr[-5:]) or "no output"
        return SimulatorError(
            f"the habitat bridge ({self.python}) died during {call}"
            f"{'' if code is None else f' (exit status {code})'}: {tail}"
        )

    def _call(self, call: str, *args: Any) -> tuple[Any, list[npt.NDArray[Any]]]:
        with self._lock:
            stdin, stdout = self._process.stdin, self._process.stdout
            assert stdin is not None
            assert stdout is not None
            try:
                stdin.write((json.dumps({"call": call, "args": list(args)}) + "\n").encode())
                stdin.flush()
                line = stdout.readline()
            except (BrokenPipeError, OSError) as err:
                raise self._died(call) from err
            if not line:
                raise self._died(call)
            try:
                header = json.loads(line)
            except ValueError as err:
                raise SimulatorError(
                    f"the habitat bridge answered {call} with {line[:120]!r}, not the protocol"
                ) from err
            arrays = []
            for dtype, shape in header.get("arrays", []):
                kind = np.dtype(dtype).newbyteorder("<")
                size = int(np.prod(shape)) * kind.itemsize
                data = stdout.read(size)
                if len(data) != size:
                    raise self._died(call)
                arrays.append(
                    np.frombuffer(data, dtype=kind).reshape(shape).astype(np.dtype(dtype))
                )
        if "error" in header:
            raise SimulatorError(f"habitat {call}: {header['error']}: {header.get('message', '')}")
        return header.get("ok"), arrays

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

    def close(self) -> None:
        """End the bridge's process and close its pipes."""
        if self._process.poll() is None:
            with contextlib.suppress(SimulatorError):  # a dead bridge has nothing left to close
                self._call("close")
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


def default_python() -> str:
    """This interpreter (for a bridge to a stand-in, or habitat installed here)."""
    return sys.executable
