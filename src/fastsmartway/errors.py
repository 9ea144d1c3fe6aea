"""The exception tree of fastsmartway, drawn once.

::

    FastSmartWayError
    └── InvalidInputError (also ValueError)   bad arguments: arrays, poses, configuration

Every exception the package raises on purpose derives from
:class:`FastSmartWayError`, so a robot stack can catch the package's errors in
one place. Messages say which argument was wrong, what was expected and what
came.
"""

from __future__ import annotations

__all__ = ["FastSmartWayError", "InvalidInputError"]


class FastSmartWayError(Exception):
    """Base class of every error raised on purpose by fastsmartway."""


class InvalidInputError(FastSmartWayError, ValueError):
    """An argument has the wrong shape, dtype, range or type.

    The message names the argument, what was expected and what was received.
    """
