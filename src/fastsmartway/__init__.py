"""fastsmartway: zero-shot vision-and-language navigation from three frontal RGB-D views.

The public surface is :data:`__all__`. Importing the package compiles
nothing and reads no environment; call :func:`warmup` to compile (or load)
the numba kernels before the first request.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

from .camera import Intrinsics, View
from .describe import (
    ColumnScan,
    DescriberConfig,
    Direction,
    SpatialDescription,
    column_distances,
    describe_frontal,
    describe_panorama,
    direction_label,
    spatial_sentence,
    warmup,
)
from .errors import FastSmartWayError, InvalidInputError

try:
    __version__ = version("fastsmartway")
except PackageNotFoundError:  # pragma: no cover - running from an uninstalled tree
    __version__ = "0+unknown"

__all__ = [
    "ColumnScan",
    "DescriberConfig",
    "Direction",
    "FastSmartWayError",
    "Intrinsics",
    "InvalidInputError",
    "SpatialDescription",
    "View",
    "column_distances",
    "describe_frontal",
    "describe_panorama",
    "direction_label",
    "spatial_sentence",
    "warmup",
]
