"""The ``fastsmartway`` command: demo, eval, describe, prompt, view, warmup, stretch,
habitat-check; one module per command (``docs/architecture.md``).

Errors are one line on stderr and exit status 2; ``--help`` works for every command.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Sequence
from typing import Any

from .common import CommandError, Parser
from .compare import compare_parser, run_compare
from .demo import demo_parser, run_demo
from .describe import describe_parser, run_describe
from .evaluate import eval_parser, run_eval
from .prompt import prompt_parser, run_prompt
from .robots import robot_parsers, run_habitat_check, run_stretch
from .tools import run_view, run_warmup, tools_parsers

__all__ = ["main", "make_parser"]


def make_parser() -> argparse.ArgumentParser:
    """The command line's parser (every command and flag)."""
    parser = Parser(
        prog="fastsmartway",
        description="Fast-SmartWay: zero-shot VLN from three frontal RGB-D views.",
    )
    from .._version import __version__

    parser.add_argument("--version", action="version", version=f"fastsmartway {__version__}")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for add in (demo_parser, eval_parser, compare_parser, describe_parser, prompt_parser,
                robot_parsers, tools_parsers):  # fmt: skip
        add(commands)
    return parser


class _PipeSafe:
    """stdout that a reader closing early (``fastsmartway demo | head -3``) cannot break: the
    rest of the output goes nowhere and the command goes on (its files are still written)."""

    def __init__(self, stream: Any) -> None:
        self._stream = stream
        self._closed = False

    def write(self, text: str) -> int:
        if not self._closed:
            try:
                return int(self._stream.write(text))
            except BrokenPipeError:
                self._silence()
        return len(text)

    def flush(self) -> None:
        if not self._closed:
            try:
                self._stream.flush()
            except BrokenPipeError:
                self._silence()

    def _silence(self) -> None:
        """The reader is gone: later writes and flushes (at exit too) go to /dev/null."""
        self._closed = True
        with contextlib.suppress(OSError, ValueError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), self._stream.fileno())

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    if not isinstance(sys.stdout, _PipeSafe):
        sys.stdout = _PipeSafe(sys.stdout)
    args = make_parser().parse_args(argv)
    from ..errors import FastSmartWayError

    handlers = {
        "demo": run_demo,
        "eval": run_eval,
        "compare": run_compare,
        "describe": run_describe,
        "prompt": run_prompt,
        "warmup": run_warmup,
        "habitat-check": run_habitat_check,
        "view": run_view,
        "stretch": run_stretch,
    }
    try:
        return handlers[args.command](args)
    except (CommandError, FastSmartWayError, OSError, ValueError) as err:
        message = str(err).splitlines()[0] if str(err) else type(err).__name__
        print(f"fastsmartway: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("fastsmartway: interrupted", file=sys.stderr)
        return 130
