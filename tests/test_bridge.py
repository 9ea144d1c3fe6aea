"""The habitat bridge against unkind children: a GL banner on stdout, secrets in the
environment, arrays of a refused dtype, a child that hangs or dies; headers checked."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fastsmartway import SimulatorError
from fastsmartway.habitat import BridgeBackend, HabitatFactory
from fastsmartway.habitat.backend import MAX_ARRAY_BYTES, _header, child_environment
from test_habitat import STANDIN, r2r_episodes, scenes  # noqa: F401  (the fixture)

TESTS = str(Path(__file__).resolve().parent)


def bridge(kind: str, **kwargs) -> BridgeBackend:
    env = {**os.environ, "PYTHONPATH": TESTS, "OPENAI_API_KEY": "sk-secret-key-123"}
    return BridgeBackend(sys.executable, backend=f"bridge_standins:{kind}", env=env, **kwargs)


def test_a_banner_on_the_childs_stdout_does_not_shift_any_reply(scenes):  # noqa: F811
    """The stand-in prints habitat-sim's GL banner to fd 1 when it loads its first scene (as
    habitat-sim does): every later answer is still the answer to its own call."""
    from fastsmartway.habitat import HabitatEnvironment

    episode = r2r_episodes((5,))[0]
    b = BridgeBackend(sys.executable, backend=STANDIN)
    try:
        env = HabitatEnvironment(b, scenes)
        env.reset(episode)  # load_scene: the banner is printed here
        state = b.get_agent_state()
        assert state[0] == pytest.approx(list(episode.start_position), abs=1e-6)
        assert b.geodesic_distance(episode.start_position, episode.start_position) == 0.0
        far = b.geodesic_distance(episode.start_position, episode.goal_position)
        assert far == pytest.approx(env.geodesic_distance(episode.start_position,
                                                          episode.goal_position))  # fmt: skip
    finally:
        b.close()


def test_the_child_gets_no_secrets():
    """OPENAI_API_KEY (and any *KEY*, *TOKEN*, *SECRET*, *PASSWORD*) stays with the parent."""
    b = bridge("EnvironmentReporting")
    try:
        assert b.geodesic_distance([0, 0, 0], [1, 0, 0]) == 0.0
    finally:
        b.close()
    kept = child_environment({"PATH": "/bin", "OPENAI_API_KEY": "k", "HF_TOKEN": "t",
                              "MY_PASSWORD": "p", "AZURE_OPENAI_ENDPOINT": "e"})  # fmt: skip
    assert kept == {"PATH": "/bin"}


def test_a_refused_dtype_fails_the_bridge_and_it_is_never_reused():
    """An array of dtype object: a SimulatorError naming the protocol, the child killed, and
    every later call refused (a failed bridge is never reused)."""
    b = bridge("ObjectArrays")
    try:
        with pytest.raises(SimulatorError, match=r"broke the protocol .*allowed dtype"):
            b.render([0.0])
        assert not b.alive
        with pytest.raises(SimulatorError, match="failed before; not reused"):
            b.geodesic_distance([0, 0, 0], [1, 0, 0])
    finally:
        b.close()


def test_a_hung_child_times_out_and_close_is_bounded():
    """No answer within timeout_s: SimulatorError saying so; close() returns promptly."""
    b = bridge("Silent", timeout_s=1.0)
    start = time.monotonic()
    with pytest.raises(SimulatorError, match="gave no answer within 1 s"):
        b.get_agent_state()
    assert time.monotonic() - start < 10
    start = time.monotonic()
    b.close()
    assert time.monotonic() - start < 15


def test_the_factory_replaces_a_failed_bridge(scenes):  # noqa: F811
    """A bridge that failed is replaced for the next episode (it used to be reused, every row
    after it an error)."""
    factory = HabitatFactory(str(scenes), python=sys.executable, backend=STANDIN)
    env = factory()
    first = env.backend
    first._fail("test", "was made to fail")
    again = factory()
    assert again.backend is not first
    assert again.backend.alive
    factory.close()


@pytest.mark.parametrize(
    ("line", "problem"),
    [
        (b'{"ok": 1, "arrays": [["float32", [100000, 100000, 100000]]]}\n', "bytes"),
        (b'{"ok": 1, "arrays": [["float32", [-1]]]}\n', "shape"),
        (b'{"ok": 1, "arrays": [["object", [1]]]}\n', "dtype"),
        (b"5\n", "header object"),
        (b"x" * 70000 + b"\n", "line over"),
        (b'{"ok": 1', "line over"),  # no newline: cut off
        (b"not json\n", "not JSON"),
    ],
)
def test_headers_are_validated_before_anything_is_read(line, problem):
    """A header claiming 100 GB, a negative shape, a refused dtype, a number, a huge line:
    each is named, nothing is allocated or waited for."""
    result = _header(line)
    assert isinstance(result, str)
    assert problem in result
    assert MAX_ARRAY_BYTES < 4e15


def test_the_stand_ins_try_step_slides_along_walls_as_habitat_does(scenes):  # noqa: F811
    """habitat-sim's navmesh try_step slides along a wall met at an angle; the stand-in does
    too (it used to stop at first contact, kinder than the real one). habitat-check measures
    the free run stepwise, so the slide does not overstate it."""
    import math

    from fastsmartway.episode import habitat_to_world, world_to_habitat
    from fastsmartway.habitat import HabitatEnvironment
    from fastsmartway.habitat.check import _free_run
    from fastsmartway.habitat.standin import SimulatorBackend

    episode = r2r_episodes((5,))[0]
    backend = SimulatorBackend()
    env = HabitatEnvironment(backend, scenes)
    env.reset(episode)
    sx, sy, _ = habitat_to_world(episode.start_position)
    slid = 0
    for angle in range(0, 360, 15):
        d = (math.cos(math.radians(angle)), math.sin(math.radians(angle)))
        end = world_to_habitat((sx + 10 * d[0], sy + 10 * d[1], 0.0))
        x, y, _ = habitat_to_world(backend.try_step(list(episode.start_position), list(end)))
        along = (x - sx) * d[0] + (y - sy) * d[1]
        across = abs(-(x - sx) * d[1] + (y - sy) * d[0])
        free = _free_run(env, list(episode.start_position), np.asarray(
            [end[i] - episode.start_position[i] for i in range(3)]) / 10.0)  # fmt: skip
        assert free <= along + 0.06  # stepwise never more than the straight part of a slide
        slid += across > 0.1  # the agent went sideways along a wall
    assert slid > 0


# -- the second round of unkind children (issue: a paid run and a shared folder you can trust) --


def test_a_child_that_floods_stderr_and_dies_gives_a_bounded_message(tmp_path):
    """20 MB on stderr, then death: the SimulatorError quotes at most 2,000 characters of the
    last 64 KB kept (it used to carry all 20 MB into every record and results row)."""
    b = bridge("Noisy")
    try:
        with pytest.raises(SimulatorError) as caught:
            b.render([0.0])
        message = str(caught.value)
        assert "died (exit status 7)" in message
        assert message.endswith("the last words")
        assert len(message) < 2300
        assert len(b._stderr) <= 64 * 1024
    finally:
        b.close()


def test_a_zero_and_huge_shape_is_refused_kills_the_child_and_close_does_not_raise():
    """[0, 2**62, 2**62] holds no bytes but cannot be reshaped: refused by the header check
    (every dimension bounded), the child killed, and close() quiet."""
    assert "bad array shape" in _header(
        b'{"ok": null, "arrays": [["float32", [0, 4611686018427387904, 4611686018427387904]]]}\n'
    )
    b = bridge("ZeroAndHuge")
    with pytest.raises(SimulatorError, match="broke the protocol"):
        b.render([0.0])
    assert not b.alive
    assert b._process.poll() is not None  # killed, not left running
    b.close()  # never raises
    b.close()


def test_a_trickling_child_times_out_as_no_answer():
    """A byte every 0.1 s, never a newline: killed at timeout_s, and the message says there
    was no answer within it (not "a line over 65536 bytes")."""
    b = bridge("Trickling", timeout_s=1.0)
    try:
        with pytest.raises(SimulatorError, match="gave no answer within 1 s"):
            b.get_agent_state()
    finally:
        b.close()


def test_output_printed_while_numpy_is_imported_does_not_break_the_protocol(tmp_path):
    """A module that prints to fd 1 while numpy is being imported (a sitecustomize hook here,
    a noisy plugin in the field): the descriptors are private before numpy is imported, so the
    print goes to stderr and every reply is intact."""
    hook = tmp_path / "sitecustomize.py"
    hook.write_text(
        "import os, sys\n"
        "class Loud:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'numpy':\n"
        "            os.write(1, b'numpy is being imported\\n')\n"
        "        return None\n"
        "sys.meta_path.insert(0, Loud())\n",
        encoding="utf-8",
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), TESTS])}
    b = BridgeBackend(sys.executable, backend="bridge_standins:EnvironmentReporting", env=env)
    try:
        assert b.geodesic_distance([0, 0, 0], [1, 0, 0]) == 0.0
        assert b.geodesic_distance([0, 0, 0], [2, 0, 0]) == 0.0
    finally:
        b.close()
    assert "numpy is being imported" in bytes(b._stderr).decode()
