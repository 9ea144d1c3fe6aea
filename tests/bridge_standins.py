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


def _protocol_writer():
    """The child's private protocol stream (the script runs as ``__main__``)."""
    import sys

    return sys.modules["__main__"]._PROTOCOL[1]


class Noisy(SimulatorBackend):
    """``render`` writes 20 MB to stderr on one line, then the child dies."""

    def render(self, yaws_deg):
        os.write(2, b"x" * (20 * 1024 * 1024) + b" the last words\n")
        os._exit(7)


class ZeroAndHuge(SimulatorBackend):
    """``render`` announces an array shaped ``[0, 2**62, 2**62]`` (no bytes, a huge shape)."""

    def render(self, yaws_deg):
        writer = _protocol_writer()
        writer.write(b'{"ok": null, "arrays": [["float32", [0, 4611686018427387904, '
                     b'4611686018427387904]]]}\n')  # fmt: skip
        writer.flush()
        return []


class Trickling(SimulatorBackend):
    """``get_agent_state`` sends its answer one byte every 0.1 s, never ending the line."""

    def get_agent_state(self):
        import time

        writer = _protocol_writer()
        while True:
            writer.write(b"{")
            writer.flush()
            time.sleep(0.1)
