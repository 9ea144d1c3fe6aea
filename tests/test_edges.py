"""The edges of the real world (issue rows of docs/failures.md): precise one-line messages,
output closed early, a reset during a step."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest

import replies
from fastsmartway import Completion, NavigationError, Navigator
from fastsmartway.testing import FixedSensor, RecordingRobot


def cli(*args, env=None, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "fastsmartway.cli", *args], capture_output=True, text=True,
        timeout=300, env=env, cwd=cwd,
    )  # fmt: skip


def test_demo_into_a_closed_pipe_still_writes_its_files(tmp_path):
    """`fastsmartway demo | head -3`: exit 0 and the map, scene and trace written (it exited
    2 with "Broken pipe" and wrote nothing)."""
    out = tmp_path / "demo"
    shell = f"{sys.executable} -m fastsmartway.cli demo --out {out} | head -3"
    done = subprocess.run(["bash", "-o", "pipefail", "-c", shell], capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert len(done.stdout.splitlines()) == 3
    assert "Broken pipe" not in done.stderr
    assert {p.name for p in out.iterdir()} >= {"map.png", "scene.json", "trace.jsonl"}


def test_precise_one_line_messages(tmp_path):
    """--version; describe on a folder; a negative retry count; --out on a file."""
    from fastsmartway import __version__

    version = cli("--version")
    assert version.returncode == 0
    assert version.stdout.strip() == f"fastsmartway {__version__}"
    folder = cli("describe", str(tmp_path))
    assert folder.returncode == 2
    assert "a folder; expected a depth image file" in folder.stderr
    env = {"PATH": "/usr/bin:/bin", "FASTSMARTWAY_MODEL": "m", "FASTSMARTWAY_MAX_RETRIES": "-1"}
    retries = cli("demo", "--out", str(tmp_path / "d"), env=env)
    assert retries.returncode == 2
    assert "FASTSMARTWAY_MAX_RETRIES: expected a whole number of retries >= 0, got '-1'" in (
        retries.stderr
    )
    (tmp_path / "file").write_text("x")
    on_file = cli("demo", "--out", str(tmp_path / "file"))
    assert on_file.returncode == 2
    assert "a file is there; expected a folder" in on_file.stderr
    assert "Errno" not in on_file.stderr
    for done in (folder, retries, on_file):
        assert len(done.stderr.strip().splitlines()) == 1


class SlowMLLM:
    def __init__(self):
        self.started = threading.Event()

    def complete(self, prompt, *, response_schema=None):
        self.started.set()
        time.sleep(0.5)
        return Completion(replies.initial(1, 1.0))


def test_reset_during_a_step_is_refused():
    """reset() while another thread is inside step(): NavigationError, like a concurrent
    step(); the running step finishes in its own episode."""
    mllm = SlowMLLM()
    nav = Navigator(mllm, FixedSensor(), RecordingRobot())
    nav.reset("Walk to the kitchen.")
    worker = threading.Thread(target=nav.step)
    worker.start()
    assert mllm.started.wait(5)
    with pytest.raises(NavigationError, match="reset\\(\\) called while a step\\(\\)"):
        nav.reset("Another episode.")
    worker.join()
    assert len(nav.records) == 1
    assert nav.records[0].phase == "initial"
