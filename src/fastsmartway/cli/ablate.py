"""``fastsmartway eval ... --ablate fpbr,disambiguation``: the paper's ablation (Table III) as one
command: the full configuration and an arm with each named switch off, alone and all together,
on the same episodes, each arm resumable in ``OUT/<arm>/``, then ``OUT/compare.*`` with every arm
against the full one (``docs/evaluation.md``, "Comparing runs")."""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from .common import CommandError

__all__ = ["SWITCHES", "ablation_arms", "run_ablation"]

SWITCHES = ("fpbr", "disambiguation")
"""The mechanisms an ablation turns off (``AgentConfig``'s switches of the same names)."""


def ablation_arms(switches: Sequence[str]) -> list[tuple[str, dict[str, bool]]]:
    """The arms: ``full`` first, then each switch off alone, then all off together (when more
    than one): (folder name, the switches turned off)."""
    arms: list[tuple[str, dict[str, bool]]] = [("full", {})]
    arms += [(f"no-{name}", {name: False}) for name in switches]
    if len(switches) > 1:
        arms.append(("-".join(f"no-{n}" for n in switches), dict.fromkeys(switches, False)))
    return arms


def _spent(folder: Path) -> float:
    """What an arm's results file has spent so far (error rows included)."""
    from ..eval.results import ResultsFile

    path = folder / "results.jsonl"
    if not path.is_file():
        return 0.0
    _settings, rows = ResultsFile(path).read()
    return sum(r.cost_usd or 0.0 for r in rows)


def run_ablation(
    args: argparse.Namespace,
    config: Any,
    out: Path,
    run_arm: Callable[[argparse.Namespace, Any, Path, float | None], Any],
) -> int:
    """Every arm in turn (each resumes its own results file), the cap over all of them (an
    arm may spend what the cap leaves after the others' spending), then the comparison."""
    from ..eval.compare import compare_folders, write_comparison
    from ..report_page import write_compare_page
    from .evaluate import status_of

    arms = ablation_arms(args.ablate)
    statuses = []
    for name, off in arms:
        folder = out / name
        left = None
        if args.max_cost_usd is not None:
            others = sum(_spent(out / other) for other, _ in arms if other != name)
            left = max(0.0, args.max_cost_usd - others)
            if left <= 0.0:
                raise CommandError(
                    f"the spending cap of ${args.max_cost_usd:g} is spent by the other arms; "
                    f"arm {name} does not start (resume with a higher cap)"
                )
        report = run_arm(args, dataclasses.replace(config, **off), folder, left)
        print(f"Arm {name}: SR {report.headline.get('success', {}).get('mean', 0.0) * 100:.1f} "
              f"({report.finished} finished, {report.errors} errors) in {folder}")  # fmt: skip
        statuses.append(status_of(report))
    result = compare_folders([out / name for name, _ in arms])
    paths = [*write_comparison(result, out), write_compare_page(result, out)]
    print(f"Wrote {', '.join(str(p) for p in paths)}")
    return max(statuses)
