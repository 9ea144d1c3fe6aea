"""The fastsmartway command end to end, in subprocesses."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image


def run(*args, cwd=None):
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith(("FASTSMARTWAY_", "OPENAI_", "AZURE_OPENAI_"))
    }
    return subprocess.run(
        [sys.executable, "-m", "fastsmartway.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=300,
    )


def test_demo_runs_an_episode_and_writes_trace_and_map(tmp_path):
    """demo: per-step output, metrics at the end, a readable trace and a non-trivial PNG map."""
    done = run("demo", "--seed", "3", "--out", str(tmp_path / "out"))
    assert done.returncode == 0, done.stderr
    assert "using the privileged oracle baseline" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    out = done.stdout
    assert "Instruction:" in out
    assert "[step 0] initial" in out
    assert "If you go forward" in out
    assert "decision:" in out
    assert "timings: perception" in out
    assert "Done: stop. NE" in out
    from fastsmartway import read_trace

    trace = read_trace(tmp_path / "out" / "trace.jsonl")
    assert trace.result is not None
    assert trace.result.stop_called
    image = Image.open(tmp_path / "out" / "map.png")
    assert min(image.size) > 200
    colours = image.convert("RGB").getcolors(maxcolors=100000)
    assert len(colours) > 20


def test_demo_switches_reach_the_prompts(tmp_path):
    """--no-fpbr --no-disambiguation: the demo still finishes; its trace header records the switches."""
    done = run(
        "demo",
        "--seed",
        "4",
        "--no-fpbr",
        "--no-disambiguation",
        "--mllm",
        "oracle",
        "--out",
        str(tmp_path),
    )
    assert done.returncode == 0, done.stderr
    header = json.loads((tmp_path / "trace.jsonl").read_text().splitlines()[0])
    assert header["config"]["fpbr"] is False
    assert header["config"]["disambiguation"] is False


def test_eval_writes_markdown_and_json_reports(tmp_path):
    """eval on 3 procedural episodes: the report's table and files."""
    done = run(
        "eval",
        "--episodes",
        "3",
        "--workers",
        "2",
        "--no-progress",
        "--mllm",
        "oracle",
        "--out",
        str(tmp_path),
    )
    assert done.returncode == 0, done.stderr
    assert "| SR |" in done.stdout
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["episodes"] == 3
    assert len((tmp_path / "results.jsonl").read_text().splitlines()) == 1 + 3  # settings, rows


def test_describe_npy_and_png(tmp_path):
    """describe: three .npy views give five sentences; one says why its outer two have no data;
    a 16-bit PNG needs --depth-scale."""
    for name in ("l", "f", "r"):
        np.save(tmp_path / f"{name}.npy", np.full((64, 64), 2.0, np.float32))
    done = run("describe", *(str(tmp_path / f"{n}.npy") for n in ("l", "f", "r")))
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert len(lines) == 5
    assert lines[2].startswith("If you go forward, obstacle appears at 2.")
    one = run("describe", str(tmp_path / "f.npy"))
    assert one.returncode == 0, one.stderr
    assert one.stdout.count("no depth data is available") == 2  # left and right 60
    assert one.stderr.count("no image looks there") == 2
    assert "'turn left 60 degrees': no image looks there (36 to 60 degrees)" in one.stderr
    assert "three images at yaws 30 0 -30 cover all five directions" in one.stderr
    np.save(tmp_path / "z.npy", np.zeros((64, 64), np.float32))  # no valid depth at all
    blind = run("describe", str(tmp_path / "z.npy"))
    assert blind.stderr.count("have no valid depth") == 3
    png = tmp_path / "d.png"
    Image.fromarray(np.full((32, 32), 1500, np.uint16)).save(png)
    missing = run("describe", str(png))
    assert missing.returncode == 2
    assert "--depth-scale" in missing.stderr
    scaled = run("describe", str(png), "--depth-scale", "0.001", "--panorama")
    assert scaled.returncode == 0, scaled.stderr
    rx = (np.arange(32) - 15.5) / 16.0  # from_hfov(32, 32, 90): fx = 16, cx = 15.5
    central = slice(8, 24)  # the central half of the width: columns [8, 24) of 32
    expected = float(np.mean(1.5 * np.sqrt(1 + rx[central] ** 2)))  # a flat wall 1.5 m ahead
    assert scaled.stdout.strip() == f"If you go forward, obstacle appears at {expected:.1f} meters."


def test_prompt_prints_the_rendered_prompt():
    """prompt: the step prompt of a procedural start state, with its three images."""
    done = run("prompt", "--phase", "step", "--seed", "2")
    assert done.returncode == 0, done.stderr
    assert "===== system =====" in done.stdout
    assert done.stdout.count("[image: Image") == 3
    initial = run("prompt", "--phase", "initial", "--no-fpbr")
    assert initial.stdout.count("[image: Image") == 12


@pytest.mark.parametrize(
    "args",
    [
        ("demo", "--seed", "x"),
        ("describe", "nope.npy"),
        ("bogus",),
        ("eval", "--episodes", "0"),
        ("demo", "--mllm", "openai"),
        ("describe", "a.npy", "b.npy"),
        ("describe", "a.npy", "--height", "-1"),
        ("describe", "a.npy", "--height", "0.1"),
        ("demo", "--stream"),  # the oracle answers whole: nothing to stream
        ("eval", "--stream", "--mllm", "follower", "--episodes", "1"),
        ("habitat-check", "--scenes", "."),  # no --episodes-file: required, as --help says
    ],
)
def test_bad_arguments_fail_cleanly(args, tmp_path):
    """Bad arguments: exit status 2, one line on stderr, no traceback."""
    if args[0] == "describe" and len(args) >= 3:
        for name in args[1:3]:
            if name.endswith(".npy"):
                np.save(tmp_path / name, np.ones((8, 8), np.float32))
    done = run(*args, cwd=tmp_path)
    assert done.returncode == 2
    assert "Traceback" not in done.stderr
    if args[0] == "habitat-check":  # argparse's own: the usage line, then the error
        assert "the following arguments are required: --episodes-file" in done.stderr
        return
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert done.stderr.startswith("fastsmartway")


@pytest.mark.parametrize("command", ["demo", "eval", "describe", "prompt", "warmup"])
def test_every_command_has_help(command):
    """--help works for every command."""
    done = run(command, "--help")
    assert done.returncode == 0
    assert "usage:" in done.stdout


# compiling is what these tests check: their child runs with the JIT on even when the suite
# runs with NUMBA_DISABLE_JIT=1 (nox -s tests_nojit)
JIT_ON = {k: v for k, v in os.environ.items() if k != "NUMBA_DISABLE_JIT"}


def python_with_jit(code):
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=JIT_ON
    )


def test_warmup_compiles_the_kernels_a_run_needs():
    """warmup: exit 0 and one line; afterwards the describer, DTW and simulator kernels have code."""
    done = run("warmup")
    assert done.returncode == 0, done.stderr
    assert "kernels compiled or loaded from cache" in done.stdout
    code = (
        "import fastsmartway\n"
        "fastsmartway.warmup()\n"
        "from fastsmartway import _kernels\n"
        "from fastsmartway.eval import _dtw\n"
        "from fastsmartway.sim import _kernels as sim_kernels\n"
        "print(bool(_kernels.frontal_bins.signatures), bool(_dtw.dtw_distance.signatures),"
        " bool(sim_kernels.render.signatures))\n"
    )
    check = python_with_jit(code)
    assert check.stdout.split() == ["True", "True", "True"], check.stderr


def test_warmup_without_the_simulator_compiles_every_robot_kernel():
    """warmup(simulator=False), a robot's start-up: every describer and clearance kernel (the
    corridor and the guard's scan included) has compiled code afterwards, none is left for the
    first step; the simulator's are not touched."""
    code = (
        "import fastsmartway, numba\n"
        "fastsmartway.warmup(simulator=False)\n"
        "from fastsmartway import _kernels\n"
        "from fastsmartway.sim import _kernels as sim_kernels\n"
        "entry = ['scan_columns', 'frontal_bins', 'panorama_bins', 'corridor']\n"
        "print(*[n for n in entry if not getattr(_kernels, n).signatures] or ['all'])\n"
        "print(bool(sim_kernels.render.signatures))\n"
    )
    check = python_with_jit(code)
    assert check.stdout.split() == ["all", "False"], check.stderr


def test_demo_run_twice_into_the_same_folder(tmp_path):
    """The demo replaces its own trace; it never appends to or interleaves with the previous one."""
    for _ in range(2):
        done = run("demo", "--seed", "1", "--out", str(tmp_path))
        assert done.returncode == 0, done.stderr
    from fastsmartway import read_trace

    assert read_trace(tmp_path / "trace.jsonl").result is not None
