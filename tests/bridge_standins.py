"""Stand-ins a habitat bridge serves in the tests (imported by the bridge's child process)."""

from __future__ import annotations

import os

import numpy as np

from fastsmartway.habitat.standin import SimulatorBackend


class EnvironmentReporting(SimulatorBackend):
    """``geodesic_distance`` answers how long the child's OPENAI_API_KEY is (0: not there)."""

    def geodesic_distance(self, a, b):
        return float(len(os.environ.get("OPENAI_API_KEY", "")))


class ObjectArrays(SimulatorBackend):
    """``render`` answers arrays of dtype object, which the protocol must refuse."""

    def render(self, yaws_deg):
        return [np.array([{"x": 1}], dtype=object)]


class Silent(SimulatorBackend):
    """``get_agent_state`` never answers (a hung child)."""

    def get_agent_state(self):
        import time

        time.sleep(3600)
