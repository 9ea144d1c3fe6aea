"""Intel RealSense frames as :class:`~fastsmartway.View` s (``pyrealsense2``, the real SDK).

Depth is aligned to the colour camera with the SDK's ``rs.align`` (so one set of intrinsics,
the colour stream's, describes both), kept as z16 with the frame's own depth units as
``depth_scale``; the RGB image is centre-cropped to a square and resized for the prompt
(224 px, as VLN-CE's). The streams are asked for explicitly (:meth:`RealSenseCamera.start`:
depth z16 and colour rgb8, 640 x 480 at 15 fps by default), not left to the device's defaults.
At 640 x 480 the D435's colour camera is about 55 degrees wide (fx ~616 px; its 69 degrees are
the 16:9 modes'), not 90: the views use its real intrinsics, and ``docs/robots.md`` says what the
narrower field changes. Camera height and pitch come from the mount. Needs the optional extra ``fastsmartway[realsense]`` (and
libusb, which the SDK's wheel links against).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from .._checks import integer
from ..camera import Intrinsics, View
from ..errors import InvalidInputError

__all__ = ["RealSenseCamera", "prompt_rgb"]


def _rs() -> Any:
    try:
        import pyrealsense2 as rs
    except ImportError as err:
        raise InvalidInputError(
            "the RealSense adapter needs the SDK: pip install 'fastsmartway[realsense]' "
            f"(pyrealsense2; it links against libusb-1.0): {err}"
        ) from err
    return rs


def prompt_rgb(image: npt.NDArray[np.uint8], size_px: int = 224) -> npt.NDArray[np.uint8]:
    """A colour image centre-cropped to a square and resized to ``size_px`` (bilinear)."""
    from PIL import Image

    height, width = image.shape[:2]
    side = min(height, width)
    top, left = (height - side) // 2, (width - side) // 2
    square = np.ascontiguousarray(image[top : top + side, left : left + side, :3])
    resized = Image.fromarray(square).resize((size_px, size_px), Image.Resampling.BILINEAR)
    return np.asarray(resized, dtype=np.uint8)


class RealSenseCamera:
    """Turns a RealSense frameset (depth and colour) into a view of the robot.

    Args:
        height_m: the camera's optical centre above the floor (the paper's Stretch: 1.25).
        pitch_deg: the camera's tilt, positive down (a Stretch head's tilt).
        rgb_size_px: the prompt image's side.

    Raises:
        InvalidInputError: the SDK is not installed.
    """

    def __init__(
        self,
        *,
        height_m: float = 1.25,
        pitch_deg: float = 0.0,
        rgb_size_px: int = 224,
        width_px: int = 640,
        height_px: int = 480,
        fps: int = 15,
    ):
        self.rs = _rs()
        self.height_m = height_m
        self.pitch_deg = pitch_deg
        self.rgb_size_px = rgb_size_px
        self.width_px = integer("width_px", width_px, 1)
        self.height_px = integer("height_px", height_px, 1)
        self.fps = integer("fps", fps, 1)
        self._align = self.rs.align(self.rs.stream.color)

    def stream_requests(self) -> list[tuple[Any, int, int, Any, int]]:
        """The streams :meth:`start` enables: (stream, width, height, format, fps) each, depth
        z16 and colour rgb8 at the same size and rate."""
        rs = self.rs
        size = (self.width_px, self.height_px)
        return [
            (rs.stream.depth, *size, rs.format.z16, self.fps),
            (rs.stream.color, *size, rs.format.rgb8, self.fps),
        ]

    def stream_config(self) -> Any:
        """An ``rs.config`` asking for exactly :meth:`stream_requests`."""
        config = self.rs.config()
        for stream, width, height, fmt, fps in self.stream_requests():
            config.enable_stream(stream, width, height, fmt, fps)
        return config

    def start(self, pipeline: Any) -> Any:
        """Start ``pipeline`` (an ``rs.pipeline``) with :meth:`stream_config`; its profile.

        Raises:
            InvalidInputError: the camera cannot stream that mode (or is not there); the
                message names the mode.
        """
        try:
            return pipeline.start(self.stream_config())
        except RuntimeError as err:
            raise InvalidInputError(
                f"the RealSense camera does not start depth z16 and colour rgb8 at "
                f"{self.width_px}x{self.height_px}, {self.fps} fps: {err}"
            ) from err

    def view(self, frames: Any, yaw_deg: float = 0.0) -> View:
        """The view of one frameset (``pipeline.wait_for_frames()``), depth aligned to colour.

        Raises:
            InvalidInputError: the frameset lacks depth or colour, or a colour format other
                than rgb8 / bgr8.
        """
        rs = self.rs
        if not isinstance(frames, rs.composite_frame):
            raise InvalidInputError(
                f"RealSense frames: expected a frameset (rs.composite_frame), got {type(frames).__name__}"
            )
        aligned = self._align.process(frames)
        depth, color = aligned.get_depth_frame(), aligned.get_color_frame()
        if not depth or not color:
            raise InvalidInputError("RealSense frames: expected a frameset with depth and colour")
        k = color.profile.as_video_stream_profile().get_intrinsics()
        intrinsics = Intrinsics(k.fx, k.fy, k.ppx, k.ppy, k.width, k.height)
        fmt = color.profile.format()
        pixels = np.asanyarray(color.get_data())
        if fmt == rs.format.bgr8:
            pixels = pixels[..., ::-1]
        elif fmt != rs.format.rgb8:
            raise InvalidInputError(f"RealSense colour format {fmt}: expected rgb8 or bgr8")
        return View(
            depth=np.array(depth.get_data(), dtype=np.uint16, copy=True),
            intrinsics=intrinsics,
            yaw_deg=yaw_deg,
            height_m=self.height_m,
            pitch_deg=self.pitch_deg,
            rgb=prompt_rgb(pixels, self.rgb_size_px),
            depth_scale=float(depth.get_units()),
        )

    def capture(self, pipeline: Any, yaw_deg: float = 0.0) -> View:
        """The next frameset of a started ``rs.pipeline`` as a view at ``yaw_deg``."""
        return self.view(pipeline.wait_for_frames(), yaw_deg)
