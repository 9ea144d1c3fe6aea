"""The argument checks the package repeats, in one place; each raises InvalidInputError.

Messages name the argument, what was expected and what came
(``docs/design.md``, "Errors"). Private: public constructors call these.
"""

from __future__ import annotations

import json
import math
import warnings
from typing import Any

import numpy as np
import numpy.typing as npt

from .errors import InvalidInputError

__all__ = [
    "boolean",
    "choice",
    "finite",
    "in_range",
    "integer",
    "jpeg_or_rgb",
    "letters",
    "loads_or_none",
    "non_negative",
    "positive",
    "positive_int",
    "relative_parts",
]

_REALS = (int, float, np.integer, np.floating)


def finite(name: str, value: Any) -> float:
    """``value`` as a float, or raise if it is not a finite real number (bools are not numbers)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, _REALS):
        raise InvalidInputError(f"{name}: expected a finite real number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise InvalidInputError(f"{name}: expected a finite real number, got {number!r}")
    return number


def non_negative(name: str, value: Any, unit: str = "metres") -> float:
    """A finite number >= 0 (a distance, a duration)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, _REALS):
        raise InvalidInputError(f"{name}: expected a finite number >= 0 {unit}, got {value!r}")
    number = float(value)
    if not math.isfinite(number) or number < 0.0:
        raise InvalidInputError(f"{name}: expected a finite number >= 0 {unit}, got {value!r}")
    return number


def integer(name: str, value: Any, low: int = 0, high: int | None = None) -> int:
    """An int (not a bool) >= ``low`` (and <= ``high`` when given)."""
    if (
        isinstance(value, (bool, np.bool_))
        or not isinstance(value, (int, np.integer))
        or value < low
        or (high is not None and value > high)
    ):
        expected = f"an integer >= {low}" if high is None else f"an integer in {low}..{high}"
        raise InvalidInputError(f"{name}: expected {expected}, got {value!r}")
    return int(value)


def positive(name: str, value: Any, unit: str = "seconds") -> float:
    """A finite number > 0 (a timeout, a rate)."""
    if (
        isinstance(value, (bool, np.bool_))
        or not isinstance(value, _REALS)
        or not math.isfinite(float(value))
        or not float(value) > 0.0
    ):
        raise InvalidInputError(f"{name}: expected finite {unit} > 0, got {value!r}")
    return float(value)


def in_range(name: str, value: Any, low: float, high: float) -> float:
    """A real number in ``[low, high]``."""
    if (
        isinstance(value, (bool, np.bool_))
        or not isinstance(value, _REALS)
        or not low <= float(value) <= high
    ):
        raise InvalidInputError(f"{name}: expected a number in [{low:g}, {high:g}], got {value!r}")
    return float(value)


def choice(name: str, value: Any, options: tuple[str, ...]) -> str:
    """One of ``options``."""
    if not isinstance(value, str) or value not in options:
        listed = ", ".join(repr(o) for o in options[:-1]) + f" or {options[-1]!r}"
        raise InvalidInputError(f"{name}: expected {listed}, got {value!r}")
    return value


def positive_int(name: str, value: Any) -> int:
    """An int (not a bool) > 0."""
    if (
        isinstance(value, (bool, np.bool_))
        or not isinstance(value, (int, np.integer))
        or value <= 0
    ):
        raise InvalidInputError(f"{name}: expected a positive integer, got {value!r}")
    return int(value)


def boolean(name: str, value: Any) -> bool:
    """A real bool (not 0/1, not a string)."""
    if not isinstance(value, bool):
        raise InvalidInputError(f"{name}: expected a bool, got {value!r}")
    return value


def letters(name: str, value: Any, allowed: str) -> str:
    """A non-empty string of distinct letters from ``allowed``."""
    if (
        not isinstance(value, str)
        or not value
        or any(c not in allowed for c in value)
        or len(set(value)) != len(value)
    ):
        raise InvalidInputError(
            f"{name}: expected distinct letters from {allowed!r}, got {value!r}"
        )
    return value


def jpeg_or_rgb(name: str, value: Any) -> npt.NDArray[np.uint8] | bytes:
    """JPEG bytes (``FF D8 ...``), or an ``(H, W, 3)`` uint8 array returned as a read-only view."""
    if isinstance(value, (bytes, bytearray, memoryview)):
        data = bytes(value)
        if not data.startswith(b"\xff\xd8"):
            raise InvalidInputError(
                f"{name}: expected JPEG bytes (starting with FF D8) or an (H, W, 3) uint8 array, "
                f"got {len(data)} bytes starting with {data[:4]!r}"
            )
        return data
    if not isinstance(value, np.ndarray):
        raise InvalidInputError(
            f"{name}: expected an (H, W, 3) uint8 array or JPEG bytes, got {type(value).__name__}"
        )
    if value.ndim != 3 or value.shape[2] != 3 or value.shape[0] == 0 or value.shape[1] == 0:
        raise InvalidInputError(
            f"{name}: expected an (H, W, 3) uint8 array, got shape {value.shape}"
        )
    if value.dtype != np.uint8:
        raise InvalidInputError(
            f"{name}: expected an (H, W, 3) uint8 array, got dtype {value.dtype}"
        )
    image: npt.NDArray[np.uint8] = value.view()
    image.flags.writeable = False
    return image


def relative_parts(path: str) -> list[str] | None:
    """The parts of ``path`` when it is a relative POSIX path with no empty, ``.`` or ``..``
    part and no backslash (a name a file from elsewhere gives, kept inside its folder); else
    None."""
    parts = path.split("/")
    if path.startswith("/") or "\\" in path or any(p in ("", ".", "..") for p in parts):
        return None
    return parts


def loads_or_none(raw: str) -> Any:
    """``raw`` decoded as JSON, or None when it is not JSON (or nests past the recursion limit)."""
    try:
        return json.loads(raw)
    except (ValueError, RecursionError):
        return None


def renamed(module: str, name: str, table: dict[str, Any]) -> Any:
    """A module ``__getattr__``'s answer for a name of 0.2 that ``table`` maps to its one
    name now: that object, with a ``DeprecationWarning`` (the names go in 0.4).

    Raises:
        AttributeError: ``name`` is not in ``table`` (as a module without it would).
    """
    if name not in table:
        raise AttributeError(f"module {module!r} has no attribute {name!r}")
    new = table[name]
    warnings.warn(f"{module}.{name} is deprecated: use {new.__name__}, which takes a scan too",
                  DeprecationWarning, stacklevel=3)  # fmt: skip
    return new
