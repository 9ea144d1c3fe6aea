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


def __getattr__(name: str) -> Any:
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'fastsmartway' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_MODULE_OF))
