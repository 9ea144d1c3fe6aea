"""The RealSense adapter through the real SDK without a camera: a software device streams
synthetic depth and colour with chosen intrinsics and depth units through rs.align."""

from __future__ import annotations

import math

import numpy as np
import pyrealsense2 as rs
import pytest

import scenes
from fastsmartway import Intrinsics, InvalidInputError, column_distances, describe_frontal
from fastsmartway.robots.realsense import RealSenseCamera, prompt_rgb

W, H = 160, 120
FX = (W / 2) / math.tan(math.radians(69.0) / 2)  # the D435's colour camera: ~69 degrees wide
CAMERA = Intrinsics(FX, FX, (W - 1) / 2, (H - 1) / 2, W, H)
WALL = [((2.0, 2.3), (-10.0, 10.0), (0.0, 2.5))]  # a wall 2 m ahead


def _intrinsics(k):
    i = rs.intrinsics()
    i.width, i.height, i.ppx, i.ppy, i.fx, i.fy = k.width, k.height, k.cx, k.cy, k.fx, k.fy
    i.model = rs.distortion.none
    i.coeffs = [0.0] * 5
    return i


class SoftwareCamera:
    """A software device with a depth and a colour stream (identity extrinsics), whose frames are
    composed into a frameset by a processing block (the SDK's syncer does not match injected
    frames), exactly what ``pipeline.wait_for_frames()`` hands over."""

    def __init__(self, depth_units, color_format=rs.format.rgb8):
        self.units = depth_units
        self.device = rs.software_device()
        self.depth_sensor = self.device.add_sensor("Depth")
        self.color_sensor = self.device.add_sensor("Color")
        self.profiles = []
        for sensor, kind, uid, bpp, fmt in (
            (self.depth_sensor, rs.stream.depth, 0, 2, rs.format.z16),
            (self.color_sensor, rs.stream.color, 1, 3, color_format),
        ):
            stream = rs.video_stream()
            stream.type, stream.uid, stream.index = kind, uid, 0
            stream.width, stream.height, stream.fps, stream.bpp, stream.fmt = W, H, 30, bpp, fmt
            stream.intrinsics = _intrinsics(CAMERA)
            self.profiles.append(rs.video_stream_profile(sensor.add_video_stream(stream)))
        self.depth_sensor.add_read_only_option(rs.option.depth_units, depth_units)
        extrinsics = rs.extrinsics()
        extrinsics.rotation = [1, 0, 0, 0, 1, 0, 0, 0, 1]
        extrinsics.translation = [0, 0, 0]
        self.profiles[0].register_extrinsics_to(self.profiles[1], extrinsics)
        self.queue = rs.frame_queue(8, keep_frames=True)
        for sensor, profile in zip(
            (self.depth_sensor, self.color_sensor), self.profiles, strict=True
        ):
            sensor.open(profile)
            sensor.start(self.queue)
        self._keep = []
        self.frame_number = 0

    def frameset(self, depth_m, rgb):
        self.frame_number += 1
        raw = np.where(np.isfinite(depth_m), np.round(depth_m / self.units), 0).astype(np.uint16)
        got = {}
        for sensor, profile, pixels, bpp in ((self.depth_sensor, self.profiles[0], raw, 2),
                                             (self.color_sensor, self.profiles[1], rgb, 3)):  # fmt: skip
            frame = rs.software_video_frame()
            frame.pixels, frame.bpp, frame.stride = pixels, bpp, W * bpp
            frame.timestamp, frame.frame_number = (
                1000.0 + 33.0 * self.frame_number,
                self.frame_number,
            )
            frame.domain, frame.profile = rs.timestamp_domain.hardware_clock, profile
            if bpp == 2:
                frame.depth_units = self.units
            self._keep.append(pixels)
            sensor.on_video_frame(frame)
        for _ in range(2):
            frame = self.queue.wait_for_frame(2000)
            got[frame.profile.stream_type()] = frame
        out = rs.frame_queue(1, keep_frames=True)
        block = rs.processing_block(
            lambda f, source: source.frame_ready(
                source.allocate_composite_frame([f, got[rs.stream.color]])
            )
        )
        block.start(out)
        block.invoke(got[rs.stream.depth])
        return out.wait_for_frame(2000).as_frameset()

    def close(self):
        for sensor in (self.depth_sensor, self.color_sensor):
            sensor.stop()
            sensor.close()


@pytest.mark.parametrize("units", [0.001, 0.0001])
def test_an_analytic_wall_comes_out_at_its_distance(units):
    """A wall 2 m ahead, z16 at the device's depth units, through rs.align: the describer reads 2 m."""
    camera = SoftwareCamera(units)
    try:
        depth = scenes.render(WALL, CAMERA)
        rgb = np.zeros((H, W, 3), np.uint8)
        rgb[..., 0] = 180
        view = RealSenseCamera(height_m=1.25).view(camera.frameset(depth, rgb))
    finally:
        camera.close()
    assert view.intrinsics.fx == pytest.approx(FX, rel=1e-5)
    assert view.intrinsics.width == W
    assert view.rgb.shape == (224, 224, 3)
    assert view.rgb[0, 0, 0] == 180
    scan = column_distances(view)
    assert scan.distance_m[W // 2] == pytest.approx(2.0, abs=0.01)
    assert "If you go forward, obstacle appears at 2." in describe_frontal([view]).text


def test_bgr_colour_is_turned_into_rgb():
    """A bgr8 colour stream: the prompt image is RGB."""
    camera = SoftwareCamera(0.001, rs.format.bgr8)
    try:
        bgr = np.zeros((H, W, 3), np.uint8)
        bgr[..., 0] = 200  # blue in BGR
        view = RealSenseCamera().view(camera.frameset(scenes.render(WALL, CAMERA), bgr))
    finally:
        camera.close()
    assert view.rgb[5, 5, 2] == 200
    assert view.rgb[5, 5, 0] == 0


def test_prompt_rgb_crops_the_centre_square():
    """A 4:3 image becomes its centre square, resized."""
    image = np.zeros((120, 160, 3), np.uint8)
    image[:, 20:140] = 255  # the centre square is all white
    out = prompt_rgb(image, 32)
    assert out.shape == (32, 32, 3)
    assert out.min() == 255
    with pytest.raises(InvalidInputError):
        RealSenseCamera().view(None)


def test_the_streams_are_asked_for_explicitly():
    """640x480 depth z16 and colour rgb8 at the frame rate, in a real rs.config, and a camera
    that cannot stream the mode is one line naming it (the SDK's RuntimeError)."""
    camera = RealSenseCamera(fps=30)
    assert camera.stream_requests() == [
        (rs.stream.depth, 640, 480, rs.format.z16, 30),
        (rs.stream.color, 640, 480, rs.format.rgb8, 30),
    ]
    assert isinstance(camera.stream_config(), rs.config)

    class Refusing:
        def start(self, config):
            assert isinstance(config, rs.config)
            raise RuntimeError("Couldn't resolve requests")

    with pytest.raises(InvalidInputError, match=r"640x480, 30 fps: Couldn't resolve"):
        camera.start(Refusing())
    with pytest.raises(InvalidInputError, match="fps"):
        RealSenseCamera(fps=0)


def test_the_colour_field_of_view_at_640x480():
    """The D435's colour camera at 640x480 (fx ~616 px) is ~55 degrees wide, and three views at
    +-30 degrees then let the safety corridor drive within +-26.5 degrees (docs/robots.md)."""
    from fastsmartway import View
    from fastsmartway.clearance import corridor_clearance, scan_obstacles

    k = Intrinsics(616.0, 616.0, 319.5, 239.5, 640, 480)
    assert math.degrees(2 * math.atan(320 / 616.0)) == pytest.approx(54.9, abs=0.05)
    views = [View(depth=np.full((480, 640), 4.0, np.float32), intrinsics=k, yaw_deg=y,
                  height_m=1.25) for y in (30.0, 0.0, -30.0)]  # fmt: skip
    scan = scan_obstacles(views)
    assert corridor_clearance(scan, 26.5).status != "uncovered"
    assert corridor_clearance(scan, 27.0).status == "uncovered"
