"""``fastsmartway compare A B [C ...] [-o OUT] [--common]``: paired comparisons of evaluation
folders (``docs/evaluation.md``, "Comparing runs")."""

from __future__ import annotations

import argparse
from typing import Any

from .common import CommandError

__all__ = ["compare_parser", "run_compare"]


def compare_parser(commands: Any) -> None:
    cp = commands.add_parser(
        "compare", help="compare evaluation folders episode by episode (each with the first)"
    )
    cp.add_argument("folders", nargs="+", metavar="FOLDER", help="eval output folders, two or more")
    cp.add_argument("-o", "--out", default="fastsmartway-compare",
                    help="where compare.json, .md and .html go (default fastsmartway-compare)")  # fmt: skip
    cp.add_argument("--common", action="store_true",
                    help="compare the episodes every folder holds (says how many pairs it dropped)")  # fmt: skip


def run_compare(args: argparse.Namespace) -> int:
    from ..eval.compare import ComparisonError, compare_folders, markdown, write_comparison
    from ..report_page import write_compare_page

    if len(args.folders) < 2:
        raise CommandError("compare needs two folders or more")
    try:
        result = compare_folders(args.folders, common=args.common)
    except ComparisonError as err:
        raise CommandError(str(err)) from err
    paths = [*write_comparison(result, args.out), write_compare_page(result, args.out)]
    print(markdown(result))
    print(f"Wrote {', '.join(str(p) for p in paths)}")
    return 0
