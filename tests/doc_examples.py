"""The docs' examples as tests (docs/architecture.md, "Examples in the docs"), through Sybil.

Every fenced ``python`` block in README.md and docs/*.md runs, in order, one namespace per
document, in a fresh working directory per document (with ``tests/`` linked into it, so the
shipped data files are where the docs say). A block whose last lines are ``# ...`` comments
right after a ``print(...)`` line must print exactly those lines. Every ``fastsmartway ...``
line of a ``bash`` block runs as a command (the installed console script) in the same
directory and must exit 0. A block whose first line is ``# needs: WHAT`` is skipped with that
reason; nothing else is skipped.

The root ``conftest.py`` hands :data:`pytest_collect_file` to pytest.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pytest
from sybil import Document, Example, Region, Sybil
from sybil.evaluators.python import pad
from sybil.parsers.markdown import CodeBlockParser

ROOT = Path(__file__).resolve().parent.parent
SHELL_LANGUAGES = ("bash", "sh", "console")
COMMAND_TIMEOUT_S = 600.0
_NEEDS = re.compile(r"\A\s*#\s*needs:\s*(.+)")


def needs(source: str) -> str | None:
    """What a block says it needs on its first line (``# needs: habitat-sim``), else None."""
    first = source.lstrip("\n").split("\n", 1)[0]
    found = _NEEDS.match(first)
    return found.group(1).strip() if found else None


def expected_output(source: str) -> list[str] | None:
    """The ``# ...`` lines that end a block right after a ``print(...)`` line: the output the
    block shows; None when it shows none."""
    lines = source.rstrip("\n").split("\n")
    end = len(lines)
    while end and lines[end - 1].startswith("# "):
        end -= 1
    if end == len(lines) or not end or "print(" not in lines[end - 1]:
        return None
    return [line[2:] for line in lines[end:]]


def commands(source: str) -> list[str]:
    """The block's ``fastsmartway ...`` command lines, backslash continuations joined."""
    joined = re.sub(r"\s*\\\n\s*", " ", source)
    return [line.strip() for line in joined.split("\n") if line.strip().startswith("fastsmartway ")]


def _skip_if_marked(example: Example) -> None:
    what = needs(example.parsed)
    if what is not None:
        pytest.skip(f"{Path(example.path).name}, line {example.line}: needs: {what}")


class PythonBlocks(CodeBlockParser):
    """``python`` blocks: run in the document's namespace; shown output compared."""

    language = "python"

    def evaluate(self, example: Example) -> None:
        __tracebackhide__ = True
        _skip_if_marked(example)
        source = pad(example.parsed, example.line + example.parsed.line_offset)
        code = compile(source, str(example.path), "exec", dont_inherit=True)
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            exec(code, example.namespace)
        example.namespace.pop("__builtins__", None)
        shown = expected_output(example.parsed)
        if shown is not None:
            printed = out.getvalue().splitlines()
            assert printed == shown, f"the block printed {printed!r}, the doc shows {shown!r}"


class ShellBlocks(CodeBlockParser):
    """Shell blocks of one language: each ``fastsmartway ...`` line runs and must exit 0. A
    block without one (``pip install``, ``conda create``) is not an example of the package's and
    is not collected."""

    def __call__(self, document: Document) -> Iterable[Region]:
        for region in super().__call__(document):
            if commands(str(region.parsed)):
                yield region

    def evaluate(self, example: Example) -> None:
        __tracebackhide__ = True
        _skip_if_marked(example)
        for command in commands(example.parsed):
            argv = shlex.split(command)
            argv[0] = _console_script()
            done = subprocess.run(
                argv,
                cwd=example.namespace["cwd"],
                capture_output=True,
                text=True,
                timeout=COMMAND_TIMEOUT_S,
                env=_environment(),
                check=False,
            )
            assert done.returncode == 0, (
                f"{command!r} exited {done.returncode}:\n{done.stdout[-2000:]}\n"
                f"{done.stderr[-2000:]}"
            )


def _console_script() -> str:
    """The ``fastsmartway`` script installed beside this interpreter (what ``pip install``
    puts on the PATH)."""
    script = Path(sys.executable).parent / "fastsmartway"
    if not script.exists():
        found = shutil.which("fastsmartway")
        if found is None:
            raise RuntimeError("the fastsmartway console script is not installed")
        return found
    return str(script)


def _environment() -> dict[str, str]:
    """A user's shell after activating the environment the tests run in: its ``bin`` first on
    the PATH (a bridge's ``python3``), no model or server configured."""
    path = os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")])
    kept = {k: v for k, v in os.environ.items() if not k.startswith(("FASTSMARTWAY_", "OPENAI_"))}
    return {**kept, "PATH": path}


def _setup(namespace: dict[str, Any]) -> None:
    cwd = Path(tempfile.mkdtemp(prefix="fastsmartway-docs-"))
    (cwd / "tests").symlink_to(ROOT / "tests", target_is_directory=True)
    namespace["cwd"] = cwd
    namespace["_previous_cwd"] = os.getcwd()
    os.chdir(cwd)


def _teardown(namespace: dict[str, Any]) -> None:
    os.chdir(namespace.pop("_previous_cwd"))
    shutil.rmtree(namespace.pop("cwd"), ignore_errors=True)


DOCS = Sybil(
    parsers=[PythonBlocks(), *(ShellBlocks(language) for language in SHELL_LANGUAGES)],
    patterns=["README.md", "docs/*.md"],
    path=str(ROOT),
    setup=_setup,
    teardown=_teardown,
    name="docs",
)

pytest_collect_file = DOCS.pytest()
