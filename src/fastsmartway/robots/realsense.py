"""Intel RealSense frames as :class:`~fastsmartway.View` s (``pyrealsense2``, the real SDK).

Depth is aligned to the colour camera with the SDK's ``rs.align`` (so one set of intrinsics,
the colour stream's, describes both), kept as z16 with the frame's own depth units as
``depth_scale``; the RGB image is centre-cropped to a square and resized for the prompt
(224 px, as VLN-CE's). The D435's colour camera is about 69 degrees wide, not 90: the views use
its real intrinsics, and ``docs/robots.md`` says what the narrower field changes. Camera height
and pitch come from the mount. Needs the optional extra ``fastsmartway[realsense]`` (and
libusb, which the SDK's wheel links against).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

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

    def __init__(self, *, height_m: float = 1.25, pitch_deg: float = 0.0, rgb_size_px: int = 224):
        self.rs = _rs()
        self.height_m = height_m
        self.pitch_deg = pitch_deg
        self.rgb_size_px = rgb_size_px
        self._align = self.rs.align(self.rs.stream.color)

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
