"""Stand-ins of the two habitat-sim APIs the bridge must drive, as small fake ``habitat_sim``
modules: 0.1.7 (VLN-CE's; ``SensorSpec`` with a string map ``parameters["hfov"]``, no
``CameraSensorSpec``) and 0.2.5 (``CameraSensorSpec`` with a float ``hfov``; its ``SensorSpec``
has no field of view at all). Both are as unkind as the pybind11 objects they copy: specs take
no attribute they do not declare (``AttributeError``), 0.1.7's ``parameters`` takes strings
only (``TypeError``), and a scene the simulator cannot load raises a bare ``RuntimeError``.

Only what ``bridge_server.HabitatSimBackend`` calls is modelled: configuration, agent state,
sensor observations (sized from the specs; the depth says the field of view it was rendered
at), ``pathfinder.try_step``, ``find_path``, ``get_topdown_view`` and ``get_bounds``.
"""

from __future__ import annotations

import enum
import math
import os
import types

import numpy as np
import quaternion  # noqa: F401  (habitat-sim imports it: np.quaternion exists from then on)


class SensorType(enum.Enum):
    COLOR = 1
    DEPTH = 2


class _Strict:
    """A pybind11-like object: assigning an undeclared attribute raises AttributeError."""

    __slots__: tuple[str, ...] = ()


class _StringMap(dict):
    """0.1.7's ``parameters``: a std::map<string, string>."""

    def __setitem__(self, key, value):
        if not isinstance(key, str) or not isinstance(value, str):
            raise TypeError(f"__setitem__(): incompatible function arguments: {key!r}, {value!r}")
        super().__setitem__(key, value)


class SensorSpec017(_Strict):
    __slots__ = ("orientation", "parameters", "position", "resolution", "sensor_type", "uuid")

    def __init__(self):
        self.uuid, self.sensor_type = "", SensorType.COLOR
        self.resolution, self.position = [128, 128], [0.0, 1.5, 0.0]
        self.orientation = [0.0, 0.0, 0.0]
        self.parameters = _StringMap(near="0.01", far="1000", hfov="90")


class SensorSpec025(_Strict):
    __slots__ = ("orientation", "position", "resolution", "sensor_type", "uuid")

    def __init__(self):
        self.uuid, self.sensor_type = "", SensorType.COLOR
        self.resolution, self.position = [128, 128], [0.0, 1.5, 0.0]
        self.orientation = [0.0, 0.0, 0.0]


class CameraSensorSpec025(SensorSpec025):
    __slots__ = ("hfov",)

    def __init__(self):
        super().__init__()
        self.hfov = 90.0


class SimulatorConfiguration(_Strict):
    __slots__ = ("gpu_device_id", "scene_id")

    def __init__(self):
        self.scene_id, self.gpu_device_id = "", 0


class AgentConfiguration(_Strict):
    __slots__ = ("height", "radius", "sensor_specifications")

    def __init__(self):
        self.sensor_specifications, self.height, self.radius = [], 1.5, 0.1


class Configuration:
    def __init__(self, sim_cfg, agents):
        self.sim_cfg, self.agents = sim_cfg, agents


class AgentState:
    def __init__(self):
        self.position = np.zeros(3, dtype=np.float32)
        self.rotation = None


class _Agent:
    def __init__(self):
        self.state = AgentState()

    def set_state(self, state):
        self.state = state

    def get_state(self):
        return self.state


class ShortestPath:
    def __init__(self):
        self.requested_start = self.requested_end = None
        self.geodesic_distance = math.inf


class _PathFinder:
    """An open floor: try_step goes where asked, geodesics are straight lines; the navmesh is
    the box ``BOUNDS`` at height 0, navigable where ``x + 2 z < 3`` (so a slice is not symmetric
    and a transposed or flipped grid shows).

    ``get_topdown_view`` is ``PathFinder::getTopDownView``: ``int(span / meters_per_pixel)``
    rows (along z) and columns (along x), samples from the bounds' lower corner by repeated
    float32 addition, navigable within 0.5 m of the height. As the bindings: 0.1.7 takes only
    ``(meters_per_pixel, height)`` (an ``eps`` is a TypeError) and, as 0.2.5, returns the
    Eigen matrix's column-major (Fortran-ordered) bool array; the bounds are float32 arrays.
    """

    BOUNDS = ((-2.0, -0.1, -1.0), (4.0, 0.1, 2.5))

    def __init__(self, version="0.2.5"):
        self.is_loaded = False
        self.version = version

    def get_bounds(self):
        lower, upper = self.BOUNDS
        return np.asarray(lower, np.float32), np.asarray(upper, np.float32)

    def get_topdown_view(self, meters_per_pixel, height, *more, **named):
        if self.version == "0.1.7" and (more or named):
            raise TypeError("get_topdown_view(): incompatible function arguments. The following "
                            "argument types are supported: (self, meters_per_pixel: float, "
                            "height: float)")  # fmt: skip
        eps = float((more or (named.get("eps", 0.5),))[0])
        lower, upper = self.get_bounds()
        step = np.float32(meters_per_pixel)
        x_res, z_res = int((upper[0] - lower[0]) / step), int((upper[2] - lower[2]) / step)
        grid = np.zeros((z_res, x_res), dtype=bool, order="F")
        z = lower[2]
        for h in range(z_res):
            x = lower[0]
            for w in range(x_res):
                grid[h, w] = abs(float(height)) <= eps and float(x) + 2.0 * float(z) < 3.0
                x = np.float32(x + step)
            z = np.float32(z + step)
        return grid

    def load_nav_mesh(self, path):
        if not os.path.isfile(path):
            return False  # as habitat-sim: False, no exception
        self.is_loaded = True
        return True

    def try_step(self, start, end):
        return np.asarray(end, dtype=np.float32)

    def find_path(self, path):
        path.geodesic_distance = float(np.linalg.norm(path.requested_end - path.requested_start))
        return True


def _field_of_view(spec, version):
    return float(spec.parameters["hfov"]) if version == "0.1.7" else float(spec.hfov)


def _simulator_class(version):
    class Simulator:
        def __init__(self, config):
            scene = config.sim_cfg.scene_id
            if not os.path.isfile(scene) or os.path.getsize(scene) < 4:
                # what habitat-sim raises from C++ (the message is its own)
                raise RuntimeError(f"ESP_CHECK failed: Cannot load {scene}")
            self.config = config
            self.pathfinder = _PathFinder(version)
            self._agent = _Agent()

        def get_agent(self, index):
            return self._agent

        def get_sensor_observations(self):
            out = {}
            for spec in self.config.agents[0].sensor_specifications:
                h, w = spec.resolution
                if spec.sensor_type is SensorType.DEPTH:
                    # depth says the field of view it was rendered at (tests read it back)
                    out[spec.uuid] = np.full((h, w), _field_of_view(spec, version), np.float32)
                else:
                    out[spec.uuid] = np.zeros((h, w, 4), dtype=np.uint8)
            return out

        def close(self):
            pass

    return Simulator


def make(version: str) -> types.ModuleType:
    """A fake ``habitat_sim`` module of ``version`` ("0.1.7" or "0.2.5")."""
    module = types.ModuleType("habitat_sim")
    module.__version__ = version
    module.SensorType = SensorType
    module.SimulatorConfiguration = SimulatorConfiguration
    module.Configuration = Configuration
    module.AgentState = AgentState
    module.ShortestPath = ShortestPath
    module.agent = types.SimpleNamespace(AgentConfiguration=AgentConfiguration)
    module.Simulator = _simulator_class(version)
    if version == "0.1.7":
        module.SensorSpec = SensorSpec017
    elif version == "0.2.5":
        module.SensorSpec = SensorSpec025
        module.CameraSensorSpec = CameraSensorSpec025
    else:
        raise ValueError(version)
    return module
