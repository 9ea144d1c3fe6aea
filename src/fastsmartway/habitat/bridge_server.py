"""The habitat side of fastsmartway's Habitat adapter: a small backend, and a stdin/stdout server.

Standalone on purpose: it imports only the standard library, numpy and (when the real backend
is used) habitat_sim, and keeps Python 3.8 syntax, so that it runs under VLN-CE's own
interpreter (habitat-sim 0.1.7 needs Python <= 3.8) while fastsmartway runs elsewhere::

    /path/to/python3.8 bridge_server.py --depth 256 --rgb 224 --hfov 90 --height 1.25

The same ``HabitatSimBackend`` class serves in-process use when ``import habitat_sim`` works
(``fastsmartway.habitat.backend`` imports this file). Protocol (``docs/habitat.md``): one JSON
line per request ``{"call": name, "args": [...]}``; each reply is a JSON line ``{"ok": result,
"arrays": [[dtype, shape], ...]}`` followed by the arrays' raw bytes in order, or
``{"error": type, "message": text}``. Arrays travel as raw little-endian bytes: ``render``'s
frames (``ok`` is null) and ``topdown_view``'s grid (``ok`` holds the navmesh bounds).
"""

from __future__ import annotations

import os
import sys


def _private_protocol():
    """The protocol's own descriptors: copies of stdin and stdout, with fd 1 then pointed at
    stderr, so that whatever else writes to stdout (habitat-sim's renderer prints a "Renderer:"
    banner from C when it makes its GL context; a print in a plugin, or in anything numpy or the
    backend imports) cannot shift a reply. Run as a script, this happens before any import but
    ``os`` and ``sys``."""
    reader = os.fdopen(os.dup(0), "rb")
    writer = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    return reader, writer


_PROTOCOL = _private_protocol() if __name__ == "__main__" else None

import argparse  # noqa: E402  (after the descriptors are private)
import importlib  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402

import numpy as np  # noqa: E402

CALLS = ("load_scene", "set_agent_state", "get_agent_state", "render", "try_step",
         "geodesic_distance", "topdown_view", "close")  # fmt: skip


def _yaw_quaternion(yaw_deg):
    """[x, y, z, w] of a rotation by ``yaw_deg`` about +y (habitat's up; CCW from above)."""
    half = math.radians(yaw_deg) / 2.0
    return [0.0, math.sin(half), 0.0, math.cos(half)]


def _quaternion_yaw_deg(q):
    """The yaw about +y of a habitat quaternion [x, y, z, w] (its forward is the rotated -z)."""
    x, y, z, w = (float(c) for c in q)
    # forward = q * (0, 0, -1) * q^-1
    fx = -2.0 * (x * z + w * y)
    fz = -(1.0 - 2.0 * (x * x + y * y))
    return math.degrees(math.atan2(-fx, -fz))


class HabitatSimBackend:
    """The few habitat-sim calls the adapter needs, on one scene at a time.

    Sensors as VLN-CE: RGB ``rgb_px`` square and depth ``depth_px`` square at ``hfov_deg``,
    mounted ``height_m`` above the agent's base. Depth is habitat-sim's raw depth sensor
    output: z-depth in metres (VLN-CE's habitat-lab wrapper normalises it to [0, 1] over
    10 m; this backend does not).
    """

    def __init__(self, depth_px=256, rgb_px=224, hfov_deg=90.0, height_m=1.25):
        import habitat_sim  # the real package; the adapter says how to install it

        self.hs = habitat_sim
        self.depth_px, self.rgb_px = int(depth_px), int(rgb_px)
        self.hfov_deg, self.height_m = float(hfov_deg), float(height_m)
        self.sim = None

    def _sensor_spec(self):
        """A camera sensor spec, on either API (feature-detected, not by version number):
        habitat-sim 0.2+ has ``CameraSensorSpec`` with a float ``hfov``; 0.1.7 (VLN-CE's) has
        only ``SensorSpec``, whose field of view is the string ``parameters["hfov"]``."""
        hs = self.hs
        if hasattr(hs, "CameraSensorSpec"):
            spec = hs.CameraSensorSpec()
            spec.hfov = self.hfov_deg
        else:
            spec = hs.SensorSpec()
            spec.parameters["hfov"] = str(self.hfov_deg)
        return spec

    def _config(self, scene_path):
        hs = self.hs
        sim_cfg = hs.SimulatorConfiguration()
        if hasattr(sim_cfg, "scene_id"):
            sim_cfg.scene_id = scene_path
        else:  # releases before 0.1.7 named it scene.id
            sim_cfg.scene.id = scene_path
        sensors = []
        for uuid, kind, size in (("rgb", hs.SensorType.COLOR, self.rgb_px),
                                 ("depth", hs.SensorType.DEPTH, self.depth_px)):  # fmt: skip
            spec = self._sensor_spec()
            spec.uuid = uuid
            spec.sensor_type = kind
            spec.resolution = [size, size]
            spec.position = [0.0, self.height_m, 0.0]
            sensors.append(spec)
        agent_cfg = hs.agent.AgentConfiguration()
        agent_cfg.sensor_specifications = sensors
        return hs.Configuration(sim_cfg, [agent_cfg])

    def load_scene(self, scene_path, navmesh_path):
        if self.sim is not None:
            self.sim.close()
        self.sim = self.hs.Simulator(self._config(scene_path))
        if not self.sim.pathfinder.is_loaded:
            self.sim.pathfinder.load_nav_mesh(navmesh_path)
        return None

    def _state(self, position, rotation):
        state = self.hs.AgentState()
        state.position = np.asarray(position, dtype=np.float32)
        x, y, z, w = rotation
        state.rotation = np.quaternion(w, x, y, z)  # numpy-quaternion, which habitat-sim uses
        return state

    def set_agent_state(self, position, rotation):
        self.sim.get_agent(0).set_state(self._state(position, rotation))
        return None

    def get_agent_state(self):
        state = self.sim.get_agent(0).get_state()
        q = state.rotation
        return [float(c) for c in state.position], [float(q.x), float(q.y), float(q.z), float(q.w)]

    def render(self, yaws_deg):
        agent = self.sim.get_agent(0)
        base = agent.get_state()
        position = [float(c) for c in base.position]
        q = base.rotation
        yaw = _quaternion_yaw_deg([q.x, q.y, q.z, q.w])
        frames = []
        try:
            for offset in yaws_deg:
                agent.set_state(self._state(position, _yaw_quaternion(yaw + float(offset))))
                obs = self.sim.get_sensor_observations()
                rgb = np.ascontiguousarray(obs["rgb"][..., :3], dtype=np.uint8)
                depth = np.ascontiguousarray(np.squeeze(obs["depth"]), dtype=np.float32)
                frames += [rgb, depth]
        finally:
            agent.set_state(base)
        return frames

    def try_step(self, start, end):
        moved = self.sim.pathfinder.try_step(
            np.asarray(start, np.float32), np.asarray(end, np.float32)
        )
        return [float(c) for c in moved]

    def geodesic_distance(self, a, b):
        path = self.hs.ShortestPath()
        path.requested_start = np.asarray(a, dtype=np.float32)
        path.requested_end = np.asarray(b, dtype=np.float32)
        found = self.sim.pathfinder.find_path(path)
        return float(path.geodesic_distance) if found else math.inf

    def topdown_view(self, meters_per_pixel, height):
        """``pathfinder.get_topdown_view`` (a bool grid, rows along +z, columns along +x, from
        the navmesh bounds' lower corner) and ``get_bounds()`` as two lists. Called with its two
        arguments positionally: 0.1.7 and 0.2.0 bind no ``eps`` (later releases default it to
        0.5, the slack 0.1.7 hard-codes); the grid may come Fortran-ordered (an Eigen matrix)
        and the bounds as numpy arrays (0.2.x) or Magnum vectors (0.3)."""
        pathfinder = self.sim.pathfinder
        if not pathfinder.is_loaded:
            raise RuntimeError("the scene has no navmesh loaded: no top-down view")
        grid = pathfinder.get_topdown_view(float(meters_per_pixel), float(height))
        lower, upper = pathfinder.get_bounds()
        bounds = [[float(c) for c in lower], [float(c) for c in upper]]
        return np.ascontiguousarray(np.asarray(grid, dtype=bool)), bounds

    def close(self):
        if self.sim is not None:
            self.sim.close()
            self.sim = None
        return None


def _write(stream, header, arrays=()):
    header = dict(header)
    header["arrays"] = [[str(a.dtype), list(a.shape)] for a in arrays]
    stream.write((json.dumps(header) + "\n").encode("utf-8"))
    for array in arrays:
        stream.write(np.ascontiguousarray(array).astype(array.dtype.newbyteorder("<")).tobytes())
    stream.flush()


def serve(backend, reader=None, writer=None):
    """Answer requests from ``reader`` (binary, line per request) until ``close`` or EOF."""
    reader = reader or sys.stdin.buffer
    writer = writer or sys.stdout.buffer
    while True:
        line = reader.readline()
        if not line:
            return
        try:
            request = json.loads(line.decode("utf-8"))
            call = request["call"]
            if call not in CALLS:
                raise ValueError(f"unknown call {call!r}")
            result = getattr(backend, call)(*request.get("args", []))
        except Exception as err:  # every failure goes back to the adapter, typed by name
            _write(writer, {"error": type(err).__name__, "message": str(err)[:2000]})
            continue
        if call == "render":
            _write(writer, {"ok": None}, result)
        elif call == "topdown_view":  # the grid travels as an array, the bounds in the header
            _write(writer, {"ok": result[1]}, [result[0]])
        else:
            _write(writer, {"ok": result})
        if call == "close":
            return


def main(argv=None):
    parser = argparse.ArgumentParser(description="fastsmartway's habitat bridge (stdin/stdout)")
    parser.add_argument("--depth", type=int, default=256)
    parser.add_argument("--rgb", type=int, default=224)
    parser.add_argument("--hfov", type=float, default=90.0)
    parser.add_argument("--height", type=float, default=1.25)
    parser.add_argument("--backend", default="", help="module:Class instead of habitat-sim (tests)")
    args = parser.parse_args(argv)
    reader, writer = _PROTOCOL if _PROTOCOL is not None else _private_protocol()
    kwargs = dict(depth_px=args.depth, rgb_px=args.rgb, hfov_deg=args.hfov, height_m=args.height)
    try:
        if args.backend:
            module, name = args.backend.split(":")
            backend = getattr(importlib.import_module(module), name)(**kwargs)
        else:
            backend = HabitatSimBackend(**kwargs)
    except Exception as err:  # reported on the first request, so the adapter sees it typed
        failure = {"error": type(err).__name__, "message": str(err)[:2000]}
        for _line in reader:
            _write(writer, failure)
        return 1
    serve(backend, reader, writer)
    return 0


if __name__ == "__main__":
    sys.exit(main())
