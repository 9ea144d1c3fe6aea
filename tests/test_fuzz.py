"""Fuzzing the readers: arbitrary bytes and JSON give only the package's own errors, quickly."""

from __future__ import annotations

import contextlib
import gzip
import json
import time

from hypothesis import HealthCheck, given, settings, strategies as st

from fastsmartway import FastSmartWayError, read_trace
from fastsmartway.decisions import parse_disambiguation, parse_initial, parse_step
from fastsmartway.eval import load_r2r_ce
from fastsmartway.sim import Scene

BOUND_S = 2.0  # per input, on this 2-core machine

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=12), inner, max_size=5)
    ),
    max_leaves=30,
)
keys = st.sampled_from(
    ["Thought", "Selected Image", "Safe Distance", "Action Option", "Degree", "Confuse",
     "Prediction", "Updated History", "Trajectory Summary", "Instruction Progress", "x"]
)  # fmt: skip
replies = st.one_of(
    st.text(max_size=300),
    st.dictionaries(keys, json_values, max_size=9).map(json.dumps),
    st.builds(lambda a, b, c: a + b + c, st.text(max_size=20), st.dictionaries(keys, json_values).map(json.dumps), st.text(max_size=20)),
)  # fmt: skip


def bounded(call):
    start = time.perf_counter()
    with contextlib.suppress(FastSmartWayError):
        call()
    assert time.perf_counter() - start < BOUND_S


@settings(max_examples=300, deadline=None)
@given(replies)
def test_parsers_raise_only_package_errors(text):
    """The three parsers on arbitrary text and JSON: a decision or a DecisionParseError."""
    bounded(lambda: parse_initial(text))
    bounded(lambda: parse_step(text))
    bounded(lambda: parse_disambiguation(text))


trace_lines = st.lists(
    st.one_of(
        st.dictionaries(st.sampled_from(["type", "format", "record", "result"]), json_values).map(json.dumps),
        st.just('{"type": "header", "format": "fastsmartway-trace/3"}'),
        st.text(max_size=40),
    ),
    max_size=5,
)  # fmt: skip


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(trace_lines, st.binary(max_size=30), st.booleans())
def test_read_trace_raises_only_trace_errors(tmp_path, lines, tail, newline):
    """read_trace on arbitrary lines (and trailing bytes): a Trace or a TraceError."""
    path = tmp_path / "t.jsonl"
    path.write_bytes(("\n".join(lines) + ("\n" if newline else "")).encode() + tail)
    bounded(lambda: read_trace(path))


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(json_values, json_values, st.booleans())
def test_load_r2r_ce_raises_only_dataset_errors(tmp_path, episodes, gt, wrap):
    """load_r2r_ce on arbitrary JSON (episodes and ground truth, plain or gzip)."""
    data = {"episodes": episodes} if wrap else episodes
    (tmp_path / "e.json.gz").write_bytes(gzip.compress(json.dumps(data).encode()))
    (tmp_path / "g.json").write_text(json.dumps(gt))
    bounded(lambda: load_r2r_ce(tmp_path / "e.json.gz", tmp_path / "g.json"))


rooms = st.fixed_dictionaries(
    {"name": json_values, "type": st.sampled_from(["bedroom", "kitchen", "lab"]),
     "x0": json_values, "y0": st.floats(-5, 5), "x1": st.floats(-5, 50), "y1": st.floats(-5, 50)}
)  # fmt: skip


@settings(max_examples=150, deadline=None)
@given(st.one_of(json_values.map(json.dumps),
                 st.fixed_dictionaries({"rooms": st.lists(rooms, max_size=3), "walls": st.lists(json_values, max_size=3),
                                        "furniture": json_values}).map(json.dumps),
                 st.text(max_size=50)))  # fmt: skip
def test_scene_from_json_raises_only_scene_errors(text):
    """Scene.from_json on arbitrary text: a Scene or a SceneError."""
    bounded(lambda: Scene.from_json(text))
