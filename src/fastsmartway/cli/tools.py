"""``fastsmartway view`` and ``warmup``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from .common import CommandError

__all__ = ["run_view", "run_warmup", "tools_parsers"]


def tools_parsers(commands: Any) -> None:
    vw = commands.add_parser("view", help="write one episode's trace as a self-contained web page")
    vw.add_argument("trace", help="a trace (.jsonl) written by demo, eval or stretch")
    vw.add_argument("-o", "--out", help="the page (default: the trace's name with .html)")
    commands.add_parser(
        "warmup",
        help="compile every numba kernel once into numba's cache (for images, CI, worker pools)",
    )


def run_view(args: argparse.Namespace) -> int:
    from ..view import write_episode_page

    trace = Path(args.trace)
    if trace.is_dir():
        raise CommandError(f"{trace}: a folder; expected a trace file (.jsonl)")
    page = write_episode_page(trace, args.out)
    print(f"Wrote {page}")
    return 0


def run_warmup(args: argparse.Namespace) -> int:
    import time

    from .._warmup import warmup

    start = time.perf_counter()
    warmup()
    print(
        f"fastsmartway: kernels compiled or loaded from cache in {time.perf_counter() - start:.1f} s"
    )
    return 0
