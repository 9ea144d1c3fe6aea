"""The spatial describer: depth views in, Fast-SmartWay's spatial sentences out.

Pipeline (all pure): depth -> point cloud -> per-column nearest obstacle ->
5 frontal bins or one value per panorama view -> thresholded sentences. The
pixel work is one numba kernel call per request (``_kernels``); this module
validates, bins the labels and words the result. Frames and units are those
of ``docs/conventions.md``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple

import numpy as np
import numpy.typing as npt

from . import _kernels
from ._checks import boolean, finite, integer, renamed
from .camera import Intrinsics, View, wrap_deg
from .errors import InvalidInputError

__all__ = [
    "ColumnScan",
    "DescriberConfig",
    "Direction",
    "SpatialDescription",
    "Status",
    "ViewsScan",
    "column_distances",
    "describe_frontal",
    "describe_panorama",
    "direction_label",
    "panorama_half_width_deg",
    "scan_views",
    "spatial_sentence",
    "warm_kernels",
]

Status = Literal["very_close", "obstacle", "clear", "no_data"]


@dataclass(frozen=True, slots=True)
class DescriberConfig:
    """Settings of the spatial describer (defaults from the paper and VLN-CE).

    Attributes:
        close_m: below this a direction reads "very close obstacle".
        mid_m: from ``close_m`` up to this, "obstacle appears at d meters";
            from here on, "path is clear".
        min_obstacle_height_m: points lower than this above the floor are floor.
        max_obstacle_height_m: points higher than this are overhead.
        max_range_m: depth beyond this (or +inf) is "nothing within range";
            distances are clipped to it.
        bottom_half: use only the rows ``v >= H // 2`` (as the paper does).
        frontal_span_deg: the frontal description covers
            ``[-span, +span]`` degrees around the robot's heading.
        frontal_bins: number of equal bins over that span.
        frontal_crop_deg: each frontal view contributes only the columns
            within this many degrees of its own yaw (the paper's centre crop).
        panorama_crop_fraction: each panorama view is summarised over the
            central fraction of its width (the paper: columns [64, 192] of 256, the
            central half: 0.5, +-26.57 degrees at a 90-degree field of view); as a
            fraction, other resolutions and fields of view follow.
        panorama_half_width_deg: instead of the fraction, the columns within this
            many degrees of the view's yaw (None: from the fraction).
        decimals: digits printed after the point in the sentences.

    Raises:
        InvalidInputError: on a value outside its meaningful range.
    """

    close_m: float = 0.5
    mid_m: float = 4.0
    min_obstacle_height_m: float = 0.15
    max_obstacle_height_m: float = 1.5
    max_range_m: float = 10.0
    bottom_half: bool = True
    frontal_span_deg: float = 60.0
    frontal_bins: int = 5
    frontal_crop_deg: float = 30.0
    panorama_crop_fraction: float = 0.5
    panorama_half_width_deg: float | None = None
    decimals: int = 1
    _scan_args: tuple[bool, float, float, float] = field(
        init=False, repr=False, compare=False, default=(True, 0.0, 0.0, 0.0)
    )
    _number_format: str = field(init=False, repr=False, compare=False, default=".1f")
    _frontal_args: tuple[float, float, int] = field(
        init=False, repr=False, compare=False, default=(0.0, 0.0, 0)
    )

    def __post_init__(self) -> None:
        floats = (
            "close_m", "mid_m", "min_obstacle_height_m", "max_obstacle_height_m",
            "max_range_m", "frontal_span_deg", "frontal_crop_deg", "panorama_crop_fraction",
        )  # fmt: skip
        for name in floats:
            object.__setattr__(self, name, finite(f"DescriberConfig.{name}", getattr(self, name)))
        if self.panorama_half_width_deg is not None:
            half = finite("DescriberConfig.panorama_half_width_deg", self.panorama_half_width_deg)
            object.__setattr__(self, "panorama_half_width_deg", half)
        checks = (
            (self.close_m >= 0.0, "close_m", "a distance >= 0"),
            (self.mid_m > self.close_m, "mid_m", f"a distance > close_m ({self.close_m})"),
            (self.max_range_m > 0.0, "max_range_m", "a range > 0"),
            (
                self.max_obstacle_height_m > self.min_obstacle_height_m,
                "max_obstacle_height_m",
                f"a height > min_obstacle_height_m ({self.min_obstacle_height_m})",
            ),
            (0.0 < self.frontal_span_deg <= 180.0, "frontal_span_deg", "an angle in (0, 180]"),
            (0.0 < self.frontal_crop_deg <= 180.0, "frontal_crop_deg", "an angle in (0, 180]"),
            (
                0.0 < self.panorama_crop_fraction <= 1.0,
                "panorama_crop_fraction",
                "a fraction of the width in (0, 1]",
            ),
            (
                self.panorama_half_width_deg is None or 0.0 < self.panorama_half_width_deg <= 180.0,
                "panorama_half_width_deg",
                "an angle in (0, 180] or None",
            ),
        )
        for ok, name, expected in checks:
            if not ok:
                raise InvalidInputError(
                    f"DescriberConfig.{name}: expected {expected}, got {getattr(self, name)!r}"
                )
        integer("DescriberConfig.frontal_bins", self.frontal_bins, 1)
        integer("DescriberConfig.decimals", self.decimals, 0)
        boolean("DescriberConfig.bottom_half", self.bottom_half)
        scan = (
            self.bottom_half,
            self.min_obstacle_height_m,
            self.max_obstacle_height_m,
            self.max_range_m,
        )
        object.__setattr__(self, "_scan_args", scan)
        object.__setattr__(self, "_number_format", f".{self.decimals}f")
        frontal = (
            math.radians(self.frontal_crop_deg),
            math.radians(self.frontal_span_deg),
            self.frontal_bins,
        )
        object.__setattr__(self, "_frontal_args", frontal)


class Direction(NamedTuple):
    """One described direction.

    Attributes:
        yaw_deg: the direction relative to the robot's heading, degrees in
            (-180, 180], counter-clockwise positive (+30 is left).
        label: the words for it ("turn left 30 degrees", "go forward", ...).
        distance_m: the mean nearest-obstacle distance over the direction's
            columns, metres; None when no column had data.
        min_distance_m: the smallest of those column distances (the
            clearance a safety check should use); None when no data.
        azimuth_range_deg: ``(low, high)`` azimuths the value was taken over.
        status: ``"very_close"``, ``"obstacle"``, ``"clear"`` or ``"no_data"``,
            decided on the mean itself against the thresholds, as the paper does
            (the printed number is rounded to ``decimals``).
        sentence: the sentence for the prompt.
    """

    yaw_deg: float
    label: str
    distance_m: float | None
    min_distance_m: float | None
    azimuth_range_deg: tuple[float, float]
    status: Status
    sentence: str


@dataclass(frozen=True, slots=True, eq=False)
class SpatialDescription:
    """An immutable spatial description: directions in output order.

    Two descriptions compare equal (and hash equal) when their sentences
    are equal, which is what the agent's anti-stuck rule compares.
    """

    kind: Literal["frontal", "panorama"]
    directions: tuple[Direction, ...]

    @property
    def sentences(self) -> tuple[str, ...]:
        """The sentences, in output order."""
        return tuple(d.sentence for d in self.directions)

    @property
    def text(self) -> str:
        """The sentences joined one per line."""
        return "\n".join(d.sentence for d in self.directions)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SpatialDescription):
            return NotImplemented
        return self.sentences == other.sentences

    def __hash__(self) -> int:
        return hash(self.sentences)

    def __len__(self) -> int:
        return len(self.directions)


_DEFAULT_CONFIG = DescriberConfig()


@dataclass(frozen=True, slots=True)
class ColumnScan:
    """Per-column nearest obstacle of one view.

    Attributes:
        azimuth_deg: float64 ``(W,)``, the azimuth each column looks along,
            degrees in (-180, 180] in the robot frame (CCW positive).
        distance_m: float64 ``(W,)``, nearest obstacle ground-plane distance
            in metres, ``max_range_m`` where the column saw only free space,
            NaN where it had no valid pixel.
    """

    azimuth_deg: npt.NDArray[np.float64]
    distance_m: npt.NDArray[np.float64]


def _format_angle(angle_deg: float) -> str:
    rounded = round(angle_deg, 1)
    return str(int(rounded)) if rounded.is_integer() else f"{rounded:.1f}"


@functools.lru_cache(maxsize=1024)
def direction_label(yaw_deg: float) -> str:
    """The words for turning to ``yaw_deg`` (CCW positive): "go forward",
    "turn left 30 degrees", "turn around", "turn right 90 degrees"."""
    yaw = yaw_deg % 360.0
    if round(yaw, 1) in (0.0, 360.0):
        return "go forward"
    if round(yaw, 1) == 180.0:
        return "turn around"
    if yaw < 180.0:
        return f"turn left {_format_angle(yaw)} degrees"
    return f"turn right {_format_angle(360.0 - yaw)} degrees"


def spatial_sentence(
    label: str, distance_m: float | None, config: DescriberConfig | None = None
) -> tuple[Status, str]:
    """The status and sentence for one direction (``docs/design.md``, "Sentences").

    The status is decided on the distance itself against ``close_m`` and
    ``mid_m``, as the paper's d_close and d_mid are (docs/describer.md); the
    distance is printed with ``config.decimals`` digits, so 3.96 m reads
    "obstacle appears at 4.0 meters" and 0.46 m "a very close obstacle". None
    or NaN means no data.

    >>> spatial_sentence("go forward", 2.34)
    ('obstacle', 'If you go forward, obstacle appears at 2.3 meters.')
    """
    if config is None:
        config = _DEFAULT_CONFIG
    elif config.__class__ is not DescriberConfig:
        _check_config(config)
    if distance_m is None or math.isnan(distance_m):
        return "no_data", f"If you {label}, no depth data is available."
    printed = format(distance_m, config._number_format)
    if distance_m < config.close_m:
        return "very_close", f"If you {label}, there is a very close obstacle."
    if distance_m < config.mid_m:
        return "obstacle", f"If you {label}, obstacle appears at {printed} meters."
    return "clear", f"If you {label}, path is clear for moving forward in {printed} meters."


_SENTENCES: dict[tuple[str, str, bool, bool], tuple[Status, str]] = {}


def _direction(
    yaw_deg: float,
    label: str,
    mean: float,
    minimum: float,
    azimuth_range: tuple[float, float],
    config: DescriberConfig,
) -> Direction:
    # the hot path of spatial_sentence: the sentence depends only on the label, the printed
    # number and which side of each threshold the mean lies, so it is built once per combination
    if mean != mean:  # NaN: no column had data
        status, sentence = spatial_sentence(label, None, config)
        return tuple.__new__(
            Direction, (yaw_deg, label, None, None, azimuth_range, status, sentence)
        )
    printed = format(mean, config._number_format)
    key = (label, printed, mean < config.close_m, mean < config.mid_m)
    cached = _SENTENCES.get(key)
    if cached is None:
        cached = spatial_sentence(label, mean, config)
        if len(_SENTENCES) > 100_000:
            _SENTENCES.clear()
        _SENTENCES[key] = cached
    return tuple.__new__(Direction, (yaw_deg, label, mean, minimum, azimuth_range, *cached))


def _check_config(config: Any) -> DescriberConfig:
    if not isinstance(config, DescriberConfig):
        raise InvalidInputError(f"config: expected a DescriberConfig, got {type(config).__name__}")
    return config


_KernelInput = tuple[
    tuple[npt.NDArray[np.float32], ...],
    tuple[npt.NDArray[np.float64], ...],
    tuple[npt.NDArray[np.float64], ...],
]


def _kernel_input(views: Any, argument: str, config: DescriberConfig) -> _KernelInput:
    """The depth, camera-table and parameter tuples of ``views``, validated.

    A camera at or below the obstacle band's bottom sees every point of the
    rows used as floor, so its views would read "path is clear" whatever is
    in front of it: refused (``docs/safety.md``).
    """
    if isinstance(views, View):
        raise InvalidInputError(f"{argument}: expected a sequence of View, got a single View")
    if not isinstance(views, (list, tuple, Sequence)) or len(views) == 0:
        raise InvalidInputError(
            f"{argument}: expected a non-empty sequence of View, got {views!r:.80}"
        )
    depths = []
    tables = []
    rows = []
    for index, view in enumerate(views):
        if not isinstance(view, View):
            raise InvalidInputError(
                f"{argument}[{index}]: expected a View, got {type(view).__name__}"
            )
        if view.depth is None:
            raise InvalidInputError(
                f"{argument}[{index}]: the describer needs depth, but this View has none"
            )
        if view.height_m <= config.min_obstacle_height_m:
            raise InvalidInputError(
                f"{argument}[{index}].height_m: the camera must be above the obstacle band's "
                f"bottom (min_obstacle_height_m = {config.min_obstacle_height_m:g} m) to see "
                f"obstacles, got {view.height_m:g} m; lower min_obstacle_height_m for a low camera"
            )
        depths.append(view.depth)
        tables.append(view._table)
        rows.append(view._params)
    # each View computed its camera table and parameter row when it was made
    return tuple(depths), tuple(tables), tuple(rows)  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True, eq=False)
class ViewsScan:
    """Every column of a step's views, scanned once: the describer bins it into sentences
    (:func:`frontal_description`, :func:`panorama_description`) and the safety clamp pools it
    (:func:`~fastsmartway.clearance.obstacles_of`), so a step scans its depth once.

    Attributes:
        views: the views scanned, in order.
        config: the describer settings the scan used.
        azimuth_rad: float64 ``(N,)``, each column's azimuth in the robot frame, radians in
            (-pi, pi], views concatenated.
        distance_m: float64 ``(N,)``, as :class:`ColumnScan`.
        offset_rad: float64 ``(N,)``, each column's angle off its own view's optical axis.
        starts: int64 ``(len(views) + 1,)``: view ``i``'s columns are ``starts[i]:starts[i+1]``.
    """

    views: tuple[View, ...]
    config: DescriberConfig
    azimuth_rad: npt.NDArray[np.float64]
    distance_m: npt.NDArray[np.float64]
    offset_rad: npt.NDArray[np.float64]
    starts: npt.NDArray[np.int64]

    @property
    def column_spacing_deg(self) -> float:
        """The widest angle between neighbouring columns of any one view (the clamp's
        resolution; computed when asked, the sentences do not need it)."""
        widest = []
        for i in range(len(self.views)):
            offsets = self.offset_rad[self.starts[i] : self.starts[i + 1]]
            one = float(np.max(np.abs(np.diff(offsets)))) if offsets.shape[0] > 1 else math.pi
            widest.append(one)
        return math.degrees(max(widest, default=math.pi))


def scan_views(views: Sequence[View], config: DescriberConfig | None = None) -> ViewsScan:
    """Scan every column of ``views`` for its nearest obstacle (one numba call).

    Raises:
        InvalidInputError: ``views`` is empty, holds a non-View or a View
            without depth, a camera too low for the obstacle band, or
            ``config`` is not a DescriberConfig.
    """
    return _scan(views, "views", _DEFAULT_CONFIG if config is None else _check_config(config))


def _scan(views: Any, argument: str, config: DescriberConfig) -> ViewsScan:
    depths, tables, params = _kernel_input(views, argument, config)
    azimuth, distance, offset, starts = _kernels.scan_columns(
        depths, tables, params, *config._scan_args
    )
    return ViewsScan(tuple(views), config, azimuth, distance, offset, starts)


def column_distances(view: View, config: DescriberConfig | None = None) -> ColumnScan:
    """The nearest obstacle along each image column of one depth view.

    A column's value is the minimum ground-plane distance (robot frame,
    metres) over its obstacle points: valid pixels in the rows used whose
    height above the floor lies in ``[min_obstacle_height_m,
    max_obstacle_height_m]``. Columns with valid pixels but no obstacle read
    ``max_range_m``; columns with no valid pixel read NaN. Clipped to
    ``max_range_m``.

    Raises:
        InvalidInputError: ``view`` is not a View with depth, or ``config``
            is not a DescriberConfig.
    """
    scan = _scan([view], "view", _DEFAULT_CONFIG if config is None else _check_config(config))
    azimuth_deg = np.degrees(scan.azimuth_rad)
    distance = scan.distance_m
    azimuth_deg.flags.writeable = False
    distance.flags.writeable = False
    return ColumnScan(azimuth_deg, distance)


_FRONTAL_CACHE: dict[tuple[float, int], tuple[tuple[float, str, tuple[float, float]], ...]] = {}


def _frontal_layout(
    span_deg: float, n_bins: int
) -> tuple[tuple[float, str, tuple[float, float]], ...]:
    """Yaw, label and azimuth range of each frontal bin, left to right."""
    key = (span_deg, n_bins)
    layout = _FRONTAL_CACHE.get(key)
    if layout is None:
        width = 2.0 * span_deg / n_bins
        items = []
        for k in reversed(range(n_bins)):
            low = -span_deg + k * width
            # directions are named by turns spread evenly over the span: with the
            # defaults, the paper's -60, -30, 0, +30, +60 (docs/describer.md)
            yaw = -span_deg + k * 2.0 * span_deg / (n_bins - 1) if n_bins > 1 else 0.0
            items.append((yaw, direction_label(yaw), (low, low + width)))
        layout = tuple(items)
        _FRONTAL_CACHE[key] = layout
    return layout


def _scanned(views: Sequence[View] | ViewsScan, config: DescriberConfig | None) -> ViewsScan:
    """``views`` scanned, or the scan itself (a scan keeps the config it was made with)."""
    if isinstance(views, ViewsScan):
        if config is not None and config != views.config:
            raise InvalidInputError("config: a ViewsScan keeps its own config; pass None")
        return views
    return scan_views(views, config)


def describe_frontal(
    views: Sequence[View] | ViewsScan, config: DescriberConfig | None = None
) -> SpatialDescription:
    """Describe the frontal half-plane from a few depth views (the paper's L, F, R), or from
    their :func:`scan_views` scan (the navigator scans once for the sentences and the clamp).

    Each view contributes its columns within ``frontal_crop_deg`` of its own
    yaw; the columns of all views are pooled by azimuth, and the span
    ``[-frontal_span_deg, +frontal_span_deg]`` is cut into ``frontal_bins``
    equal bins (half-open ``[low, high)``, the leftmost also closed at
    ``+span``). A bin's distance is the mean of its column values with data.
    With the defaults the five directions are, left to right, "turn left 60
    degrees", "turn left 30 degrees", "go forward", "turn right 30 degrees",
    "turn right 60 degrees".

    Args:
        views: the views, usually yaws +30, 0 and -30 degrees; each needs depth.
        config: describer settings; ``DescriberConfig()`` when None.

    Returns:
        A :class:`SpatialDescription` with ``frontal_bins`` directions.

    Raises:
        InvalidInputError: ``views`` is empty, holds a non-View or a View
            without depth, or ``config`` is not a DescriberConfig.
    """
    scan = _scanned(views, config)
    config = scan.config
    means, mins = _kernels.frontal_bins(
        scan.azimuth_rad, scan.distance_m, scan.offset_rad, *config._frontal_args
    )
    layout = _frontal_layout(config.frontal_span_deg, config.frontal_bins)
    # kernel bins run right to left, the description left to right
    directions = tuple(
        [
            _direction(yaw, label, mean, minimum, span, config)
            for (yaw, label, span), mean, minimum in zip(
                layout, reversed(means.tolist()), reversed(mins.tolist()), strict=True
            )
        ]
    )
    return SpatialDescription("frontal", directions)


def describe_panorama(
    views: Sequence[View] | ViewsScan, config: DescriberConfig | None = None
) -> SpatialDescription:
    """Describe each view of a panorama in one sentence (12 views in the paper), from the views
    or their :func:`scan_views` scan.

    View ``i`` is summarised by the mean of its column values with data whose
    azimuth lies within ``panorama_half_width_deg`` of its yaw. Its label
    follows the yaw taken modulo 360: 0 "go forward", (0, 180) "turn left
    {yaw} degrees", 180 "turn around", otherwise "turn right {360 - yaw}
    degrees". Any number of views is accepted; the output keeps view order.

    Raises:
        InvalidInputError: ``views`` is empty, holds a non-View or a View
            without depth, or ``config`` is not a DescriberConfig.
    """
    scan = _scanned(views, config)
    config = scan.config
    views = scan.views
    halves = [panorama_half_width_deg(view, config) for view in views]
    means, mins = _kernels.panorama_bins(
        scan.distance_m, scan.offset_rad, scan.starts, np.radians(np.asarray(halves, np.float64))
    )
    mean_list = means.tolist()
    min_list = mins.tolist()
    directions = []
    for i, view in enumerate(views):
        yaw = wrap_deg(view.yaw_deg)
        half = halves[i]
        directions.append(
            _direction(
                yaw,
                direction_label(yaw),
                mean_list[i],
                min_list[i],
                (yaw - half, yaw + half),
                config,
            )
        )
    return SpatialDescription("panorama", tuple(directions))


def panorama_half_width_deg(view: View, config: DescriberConfig) -> float:
    """How far off its axis a panorama view's columns count, degrees: ``config``'s
    ``panorama_half_width_deg`` when set, else the off-axis angle of the edge of the central
    ``panorama_crop_fraction`` of the width, ``atan2(fraction * W / 2 / fx, cos pitch)`` (the
    paper's columns [64, 192] of a 256-wide 90-degree view: 26.57). A column exactly on the
    edge counts (the angle is widened by :data:`EDGE_TOLERANCE_DEG`, so float rounding of a
    column's angle cannot decide it)."""
    if config.panorama_half_width_deg is not None:
        return config.panorama_half_width_deg
    k = view.intrinsics
    if k is None:
        raise InvalidInputError("a panorama view needs its depth and Intrinsics, got None")
    edge = config.panorama_crop_fraction * k.width / 2.0 / k.fx
    angle = math.degrees(math.atan2(edge, math.cos(math.radians(view.pitch_deg))))
    return angle + EDGE_TOLERANCE_DEG


EDGE_TOLERANCE_DEG = 1e-6
"""How far beyond the crop's edge a column still counts, degrees."""


def warm_kernels(config: DescriberConfig | None = None) -> None:
    """Compile the describer's kernels, or load them from numba's disk cache.

    :func:`fastsmartway.warmup` calls it with the other kernels. It compiles
    the shapes used by Fast-SmartWay: one view (``column_distances``), three
    frontal views and a 12-view panorama; other view counts compile on
    first use (and are cached on disk after that).
    """
    config = _DEFAULT_CONFIG if config is None else _check_config(config)
    intrinsics = Intrinsics.from_hfov(4, 4, 90.0)
    depth = np.ones((4, 4), np.float32)
    column_distances(View(depth=depth, intrinsics=intrinsics), config)
    describe_frontal(
        [View(depth=depth, intrinsics=intrinsics, yaw_deg=yaw) for yaw in (30.0, 0.0, -30.0)],
        config,
    )
    describe_panorama(
        [View(depth=depth, intrinsics=intrinsics, yaw_deg=30.0 * i) for i in range(12)], config
    )


def __getattr__(name: str) -> Any:  # 0.2's scan-taking names, for one release
    renames = {"frontal_description": describe_frontal, "panorama_description": describe_panorama}
    return renamed(__name__, name, renames)
