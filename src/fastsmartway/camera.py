"""Camera intrinsics and views: the input of the spatial describer.

Frames and units follow ``docs/conventions.md``: the camera frame is OpenCV's
(x right, y down, z forward), the robot frame is REP-103 (x forward, y left,
z up, origin on the floor under the robot), yaw is counter-clockwise positive
(``yaw_deg=+30`` looks 30 degrees to the LEFT), pitch is positive DOWN.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from ._checks import finite as _finite, jpeg_or_rgb, positive_int as _positive_int
from .errors import InvalidInputError

__all__ = ["Intrinsics", "View", "wrap_deg"]


def wrap_deg(angle_deg: float) -> float:
    """``angle_deg`` moved into (-180, 180], where the package compares azimuths and yaws."""
    return angle_deg - 360.0 * math.ceil((angle_deg - 180.0) / 360.0)


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Pinhole intrinsics of a depth camera, in pixels.

    ``fx`` and ``fy`` are focal lengths (> 0), ``cx`` and ``cy`` the principal
    point (pixel centres sit at integer coordinates), ``width`` and ``height``
    the image size the intrinsics belong to.

    Raises:
        InvalidInputError: a focal length is not positive, a value is not
            finite, or the size is not a positive integer.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy"):
            value = _finite(f"Intrinsics.{name}", getattr(self, name))
            if value <= 0.0:
                raise InvalidInputError(
                    f"Intrinsics.{name}: expected a positive focal length in pixels, got {value!r}"
                )
            object.__setattr__(self, name, value)
        for name in ("cx", "cy"):
            object.__setattr__(self, name, _finite(f"Intrinsics.{name}", getattr(self, name)))
        for name in ("width", "height"):
            object.__setattr__(self, name, _positive_int(f"Intrinsics.{name}", getattr(self, name)))

    @classmethod
    def from_hfov(cls, width: int, height: int, hfov_deg: float = 90.0) -> Intrinsics:
        """Square-pixel intrinsics from a horizontal field of view in degrees.

        ``fx = fy = (width / 2) / tan(hfov / 2)``, ``cx = (width - 1) / 2``,
        ``cy = (height - 1) / 2``. VLN-CE's depth camera is
        ``Intrinsics.from_hfov(256, 256, 90.0)``.

        Raises:
            InvalidInputError: ``hfov_deg`` is not in (0, 180) or the size is
                not a positive integer.
        """
        width = _positive_int("width", width)
        height = _positive_int("height", height)
        hfov = _finite("hfov_deg", hfov_deg)
        if not 0.0 < hfov < 180.0:
            raise InvalidInputError(f"hfov_deg: expected a value in (0, 180) degrees, got {hfov!r}")
        focal = (width / 2.0) / math.tan(math.radians(hfov) / 2.0)
        return cls(focal, focal, (width - 1) / 2.0, (height - 1) / 2.0, width, height)


@functools.lru_cache(maxsize=256)
def _column_table(fx: float, cx: float, width: int, pitch_deg: float) -> npt.NDArray[np.float64]:
    """Per-column ray geometry of one camera, float64 ``(2, width)``, read-only.

    Row 0: the angle of column ``u`` off the optical axis,
    ``atan2((u - cx) / fx, cos(pitch))`` in radians (columns right of the
    axis are positive, so the column's azimuth is ``yaw - angle``). Row 1:
    ``((u - cx) / fx) ** 2``. Depends only on the camera, so it is computed
    once per camera model and shared by every view of it.
    """
    slope = (np.arange(width, dtype=np.float64) - cx) / fx
    table = np.stack([np.arctan2(slope, math.cos(math.radians(pitch_deg))), slope * slope])
    table.flags.writeable = False
    return table


_FLOAT_DTYPES = (np.float16, np.float32, np.float64)


def _depth_metres(
    depth: Any, depth_scale: float | None, intrinsics: Intrinsics | None
) -> npt.NDArray[np.float32]:
    """Validate a depth image and return it as read-only, C-ordered float32 metres."""
    if not isinstance(depth, np.ndarray):
        raise InvalidInputError(
            f"depth: expected a 2-D numpy array of z-depth, got {type(depth).__name__}"
        )
    if depth.ndim != 2:
        raise InvalidInputError(
            f"depth: expected a 2-D array (height, width), got shape {depth.shape}"
        )
    if depth.shape[0] == 0 or depth.shape[1] == 0:
        raise InvalidInputError(f"depth: expected a non-empty image, got shape {depth.shape}")
    if intrinsics is None:
        raise InvalidInputError("intrinsics: a view with depth needs its Intrinsics, got None")
    expected = (intrinsics.height, intrinsics.width)
    if depth.shape != expected:
        raise InvalidInputError(
            f"depth: shape {depth.shape} does not match the intrinsics' (height, width) {expected}"
        )
    if depth.dtype == np.uint16:
        if depth_scale is None:
            raise InvalidInputError(
                "depth_scale: uint16 depth needs an explicit scale to metres "
                "(0.001 for millimetres), got None"
            )
    elif depth.dtype.type not in _FLOAT_DTYPES:
        raise InvalidInputError(
            f"depth: expected float16/float32/float64 metres, or uint16 with depth_scale, "
            f"got dtype {depth.dtype}"
        )
    if depth_scale is not None:
        scale = _finite("depth_scale", depth_scale)
        if scale <= 0.0:
            raise InvalidInputError(
                f"depth_scale: expected a positive factor to metres, got {scale!r}"
            )
        with np.errstate(over="ignore", invalid="ignore"):
            metres = np.multiply(depth, scale, dtype=np.float32)
        overflow = np.isinf(metres) & np.isfinite(depth)
        if overflow.any():
            raise InvalidInputError(
                f"depth_scale: {scale!r} turns finite depths into infinity in float32 "
                "(expected the factor from stored units to metres, e.g. 0.001)"
            )
    elif depth.dtype == np.float32 and depth.flags.c_contiguous:
        metres = depth.view()  # no copy; the view is made read-only below
    else:
        metres = np.ascontiguousarray(depth, dtype=np.float32)
    _plausible(metres, depth_scale)
    metres.flags.writeable = False
    return metres


MAX_PLAUSIBLE_DEPTH_M = 100.0
"""A view whose median valid depth exceeds this (metres) is refused: no indoor depth camera
sees that far, but millimetres read as metres (2000.0 for 2 m) do (``docs/conventions.md``)."""


def _plausible(metres: npt.NDArray[np.float32], depth_scale: float | None) -> None:
    """Refuse depth in the wrong unit: a median over a sample of the valid pixels beyond
    :data:`MAX_PLAUSIBLE_DEPTH_M` names the likely unit."""
    step = max(1, int(math.sqrt(metres.size / 4096)))
    sample = metres[::step, ::step]
    valid = sample[np.isfinite(sample) & (sample > 0)]
    if valid.size == 0:
        return
    median = float(np.median(valid))
    if median > MAX_PLAUSIBLE_DEPTH_M:
        unit = "millimetres" if median < 1e5 else "an unknown unit"
        hint = "depth_scale=0.001" if unit == "millimetres" else "the right depth_scale"
        raise InvalidInputError(
            f"depth: a median of {median:g} m over the valid pixels; is it in {unit}? "
            f"expected z-depth in metres (pass {hint}"
            + (", or correct it" if depth_scale is not None else "")
            + ")"
        )


def _rgb_image(rgb: Any) -> npt.NDArray[np.uint8] | bytes | None:
    return None if rgb is None else jpeg_or_rgb("rgb", rgb)


@dataclass(frozen=True, slots=True, eq=False)
class View:
    """One camera image set and its pose relative to the robot.

    Args:
        depth: z-depth along the optical axis, shape ``(H, W)`` matching the
            intrinsics; float metres, or uint16 together with ``depth_scale``.
            0, negative and NaN pixels are invalid (no information); +inf or
            values beyond the describer's ``max_range_m`` mean "nothing
            within range". Stored as a read-only C-ordered float32 array in
            metres (the caller's array is never modified, and is not copied
            when it already is C-ordered float32 without a scale).
        intrinsics: the depth camera's :class:`Intrinsics`; required with depth.
        yaw_deg: heading of the optical axis relative to the robot, degrees,
            counter-clockwise positive (+30 is 30 degrees to the left).
            Taken modulo 360 when compared.
        height_m: height of the optical centre above the floor, metres (> 0;
            the describer also needs it above the obstacle band's bottom).
        pitch_deg: tilt of the camera, degrees, positive DOWN, in (-90, 90);
            with depth, the lowest image row must look below the horizon.
        rgb: the matching colour image, ``(H', W', 3)`` uint8 (its size may
            differ from the depth's) or already-encoded JPEG bytes.
        depth_scale: factor from stored depth values to metres (0.001 for
            millimetres); required for uint16 depth, optional for float.
            Applied at construction, after which ``depth`` holds metres and
            ``depth_scale`` is None (so ``dataclasses.replace`` is safe).

    Raises:
        InvalidInputError: on any argument that does not meet the above.
    """

    depth: npt.NDArray[np.float32] | None = None
    intrinsics: Intrinsics | None = None
    yaw_deg: float = 0.0
    height_m: float = 1.25
    pitch_deg: float = 0.0
    rgb: npt.NDArray[np.uint8] | bytes | None = None
    depth_scale: float | None = None
    _params: npt.NDArray[np.float64] | None = field(
        init=False, repr=False, compare=False, default=None
    )
    _table: npt.NDArray[np.float64] | None = field(
        init=False, repr=False, compare=False, default=None
    )

    def __post_init__(self) -> None:
        if self.intrinsics is not None and not isinstance(self.intrinsics, Intrinsics):
            raise InvalidInputError(
                f"intrinsics: expected an Intrinsics, got {type(self.intrinsics).__name__}"
            )
        yaw = _finite("yaw_deg", self.yaw_deg)
        height = _finite("height_m", self.height_m)
        pitch = _finite("pitch_deg", self.pitch_deg)
        if not -90.0 < pitch < 90.0:
            raise InvalidInputError(
                f"pitch_deg: expected a tilt in (-90, 90) degrees, got {pitch!r}"
            )
        if height <= 0.0:
            raise InvalidInputError(
                f"height_m: expected the camera's height above the floor, > 0 metres, got {height!r}"
            )
        object.__setattr__(self, "yaw_deg", yaw)
        object.__setattr__(self, "height_m", height)
        object.__setattr__(self, "pitch_deg", pitch)
        if self.depth is None and self.rgb is None:
            raise InvalidInputError("View: expected depth, rgb or both, got neither")
        if self.depth is not None:
            object.__setattr__(
                self, "depth", _depth_metres(self.depth, self.depth_scale, self.intrinsics)
            )
            k = self.intrinsics
            assert k is not None
            # the lowest image row must look below the horizon, or no obstacle on the floor
            # can ever be in view (docs/safety.md)
            lowest_deg = pitch + math.degrees(math.atan2(k.height - 1 - k.cy, k.fy))
            if lowest_deg < -1e-9:
                raise InvalidInputError(
                    f"pitch_deg: with this camera's field of view the lowest image row looks "
                    f"{-lowest_deg:.1f} degrees above the horizon and the floor is never in view; "
                    f"expected pitch_deg > {pitch - lowest_deg:.1f}, got {pitch!r}"
                )
            rows = (
                k.fx,
                k.fy,
                k.cx,
                k.cy,
                height,
                math.radians(pitch),
                math.radians(yaw),
            )
            params = np.array(rows, dtype=np.float64)
            params.flags.writeable = False
            object.__setattr__(self, "_params", params)
            object.__setattr__(self, "_table", _column_table(k.fx, k.cx, k.width, pitch))
            # depth now holds metres: a replace() must not scale it twice
            object.__setattr__(self, "depth_scale", None)
        elif self.depth_scale is not None:
            raise InvalidInputError("depth_scale: given without depth")
        object.__setattr__(self, "rgb", _rgb_image(self.rgb))

    def __repr__(self) -> str:
        depth = "None" if self.depth is None else f"array{self.depth.shape}"
        if self.rgb is None:
            rgb = "None"
        elif isinstance(self.rgb, bytes):
            rgb = f"jpeg[{len(self.rgb)} bytes]"
        else:
            rgb = f"array{self.rgb.shape}"
        return (
            f"View(depth={depth}, intrinsics={self.intrinsics!r}, yaw_deg={self.yaw_deg!r}, "
            f"height_m={self.height_m!r}, pitch_deg={self.pitch_deg!r}, rgb={rgb})"
        )
