"""fastsmartway: zero-shot vision-and-language navigation from three frontal RGB-D views.

The public surface is :data:`__all__`: every name is importable from here
(``docs/architecture.md``). It is listed once, in ``__init__.pyi``, which type
checkers read and this module reads at import to learn where each name lives.
Importing the package compiles nothing and reads no environment; call
:func:`warmup` (or run ``fastsmartway warmup``) to compile the numba kernels
once. The geometry, the describer and the errors are imported with the
package; everything else on first use of one of its names, so a robot stack
that only describes depth does not pay for jinja2, pydantic or httpx.
"""

from __future__ import annotations

import importlib
import os
import re
import warnings
from typing import Any

from ._version import __version__ as __version__

_EAGER = ("camera", "describe", "errors")
"""Modules imported with the package (the rest load on first use)."""


def _read_api() -> dict[str, str]:
    """Public name -> module, from the stub's ``from .module import (name as name, ...)`` blocks.

    A two-pattern scan rather than ``ast`` keeps the import light; the stub's layout is fixed
    by ``ruff format`` and tests/test_package.py checks this scan against ``ast``.
    """
    path = os.path.join(os.path.dirname(__file__), "__init__.pyi")
    with open(path, encoding="utf-8") as stub:
        text = stub.read()
    api = {}
    for block in re.finditer(r"^from \.(\w+) import \(\n(.*?)^\)", text, re.M | re.S):
        if block.group(1) != "_version":
            for name in re.findall(r"^    (\w+) as \1,$", block.group(2), re.M):
                api[name] = block.group(1)
    return api


_MODULE_OF = _read_api()


def _api_order(name: str) -> tuple[int, str]:
    """Constants, then classes, then functions; each group sorted (ruff's RUF022 order)."""
    return (0 if name.isupper() else 1 if name[0].isupper() else 2, name)


__all__ = sorted(_MODULE_OF, key=_api_order)

for _name, _module in _MODULE_OF.items():
    if _module in _EAGER:
        globals()[_name] = getattr(importlib.import_module(f".{_module}", __name__), _name)
del _name, _module


_MOVED = {
    "ACTION_OPTIONS": "actions",
    "ActionOption": "actions",
    "Clamp": "agent",
    "Failure": "agent",
    "State": "agent",
    "Transition": "agent",
    "transition": "agent",
    "direction_label": "describe",
    "spatial_sentence": "describe",
    "CorridorLimit": "clearance",
    "corridor_clearance": "clearance",
    "DisambiguationContext": "render",
    "InitialContext": "render",
    "Observation": "render",
    "StepContext": "render",
    "TaggingContext": "render",
    "reask": "render",
    "UpdatedHistory": "decisions",
    "Subgoal": "decisions",
    "disambiguation_schema": "decisions",
    "initial_schema": "decisions",
    "step_schema": "decisions",
    "parse_disambiguation": "decisions",
    "parse_initial": "decisions",
    "parse_step": "decisions",
    "Environment": "eval",
    "EpisodeRow": "eval",
    "Report": "eval",
    "evaluate": "eval",
    "load_r2r_ce": "eval",
    "run_episode": "eval",
    "StreamTimings": "records",
    "Trace": "records",
    "TraceWriter": "records",
    "ReplyRules": "phases",
    "reply_keys": "phases",
    "RecordingMLLM": "replay",
    "ReplayMLLM": "replay",
    "ReplyReader": "reader",
    "CapReachedError": "errors",
    "DatasetError": "errors",
    "RecordingError": "errors",
    "ReplayMissError": "errors",
}
"""Names the root exported until 0.2 and now serves from their modules only
(``docs/architecture.md``, "The public surface"): still importable from here for one release,
with a ``DeprecationWarning`` naming the new home."""

_SUBPACKAGES = frozenset(
    {"cli", "eval", "habitat", "robots", "sim", "testing", "topdown", "factory", "tasks"}
    | set(_MODULE_OF.values())
    | set(_MOVED.values())
)
"""Modules served as attributes on first use (``fastsmartway.eval.evaluate``)."""


def __getattr__(name: str) -> Any:
    module = _MODULE_OF.get(name)
    if module is not None:
        value = getattr(importlib.import_module(f".{module}", __name__), name)
        globals()[name] = value
        return value
    if name in _MOVED:
        home = f"fastsmartway.{_MOVED[name]}"
        warnings.warn(
            f"fastsmartway.{name} is deprecated and leaves the root in 0.4: import it from {home}",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(importlib.import_module(home), name)
    if name in _SUBPACKAGES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'fastsmartway' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_MODULE_OF))
