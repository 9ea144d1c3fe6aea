"""ROS 2 without ROS: message conversions and bag replay, through the real rosbags package."""

from __future__ import annotations

import math
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

import scenes
from fastsmartway import Intrinsics, InvalidInputError, Move, column_distances, describe_frontal
from fastsmartway.robots.ros import (
    camera_info_to_intrinsics,
    depth_image_to_array,
    move_to_twists,
    odometry_to_pose,
    read_depth_bag,
    rgb_image_to_array,
)

TYPES = get_typestore(Stores.ROS2_HUMBLE)
CAMERA = Intrinsics.from_hfov(64, 48, 90.0)
WALL = [((2.0, 2.2), (-10.0, 10.0), (0.0, 2.5))]  # a wall 2 m ahead


def _header(stamp_ns):
    Time = TYPES.types["builtin_interfaces/msg/Time"]
    Header = TYPES.types["std_msgs/msg/Header"]
    return Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id="camera")


def depth_msg(depth_m, encoding="16UC1", stamp_ns=0):
    Image = TYPES.types["sensor_msgs/msg/Image"]
    if encoding == "16UC1":
        pixels = np.where(np.isfinite(depth_m), np.round(depth_m * 1000.0), 0).astype("<u2")
    else:
        pixels = depth_m.astype("<f4")
    h, w = depth_m.shape
    return Image(header=_header(stamp_ns), height=h, width=w, encoding=encoding, is_bigendian=0,
                 step=w * pixels.itemsize, data=np.frombuffer(pixels.tobytes(), np.uint8))  # fmt: skip


def info_msg(k=CAMERA, stamp_ns=0):
    CameraInfo = TYPES.types["sensor_msgs/msg/CameraInfo"]
    RegionOfInterest = TYPES.types["sensor_msgs/msg/RegionOfInterest"]
    return CameraInfo(
        header=_header(stamp_ns), height=k.height, width=k.width, distortion_model="plumb_bob",
        d=np.zeros(5), k=np.array([k.fx, 0, k.cx, 0, k.fy, k.cy, 0, 0, 1.0]), r=np.eye(3).ravel(),
        p=np.array([k.fx, 0, k.cx, 0, 0, k.fy, k.cy, 0, 0, 0, 1.0, 0]), binning_x=0, binning_y=0,
        roi=RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )  # fmt: skip


def write_bag(path, frames, storage=StoragePlugin.SQLITE3):
    with Writer(path, version=9, storage_plugin=storage) as writer:
        info = writer.add_connection(
            "/camera/depth/camera_info", "sensor_msgs/msg/CameraInfo", typestore=TYPES
        )
        depth = writer.add_connection(
            "/camera/depth/image_rect_raw", "sensor_msgs/msg/Image", typestore=TYPES
        )
        for i, frame in enumerate(frames):
            stamp = 10**9 + i * 10**8
            writer.write(
                info,
                stamp,
                TYPES.serialize_cdr(info_msg(stamp_ns=stamp), "sensor_msgs/msg/CameraInfo"),
            )
            writer.write(depth, stamp + 1, TYPES.serialize_cdr(depth_msg(frame, stamp_ns=stamp), "sensor_msgs/msg/Image"))  # fmt: skip


@pytest.mark.parametrize("encoding", ["16UC1", "32FC1"])
def test_depth_images_in_millimetres_and_metres(encoding):
    """16UC1 is millimetres (scale 0.001), 32FC1 metres; both give the wall at 2 m."""
    depth = scenes.render(WALL, CAMERA)
    array, scale = depth_image_to_array(depth_msg(depth, encoding))
    view_depth = array * (scale or 1.0)
    # 16UC1 has no infinity: "nothing within range" is 0 there (invalid), as drivers write it
    want = np.where(np.isfinite(depth), depth, 0.0) if encoding == "16UC1" else depth
    np.testing.assert_allclose(view_depth, want, atol=6e-4)


def test_colour_images_and_their_byte_order():
    """bgr8 comes back as RGB; a step wider than the row is honoured."""
    Image = TYPES.types["sensor_msgs/msg/Image"]
    bgr = np.zeros((2, 3, 3), np.uint8)
    bgr[..., 0] = 255  # blue
    padded = np.concatenate([bgr.reshape(2, 9), np.zeros((2, 3), np.uint8)], axis=1)
    msg = Image(header=_header(0), height=2, width=3, encoding="bgr8", is_bigendian=0, step=12,
                data=padded.ravel())  # fmt: skip
    rgb = rgb_image_to_array(msg)
    assert rgb.shape == (2, 3, 3)
    assert (rgb[..., 2] == 255).all()
    assert (rgb[..., 0] == 0).all()
    with pytest.raises(InvalidInputError, match="colour encoding"):
        rgb_image_to_array(SimpleNamespace(**{**msg.__dict__, "encoding": "yuv422"}))


def test_bad_messages_are_typed_errors():
    """An unknown depth encoding and data shorter than the image are InvalidInputErrors."""
    msg = depth_msg(np.ones((4, 4)), "16UC1")
    with pytest.raises(InvalidInputError, match="depth encoding"):
        depth_image_to_array(SimpleNamespace(**{**msg.__dict__, "encoding": "8UC1"}))
    with pytest.raises(InvalidInputError, match="does not fit"):
        depth_image_to_array(SimpleNamespace(**{**msg.__dict__, "data": msg.data[:5]}))


def test_camera_info_odometry_and_twists():
    """CameraInfo.k gives the intrinsics; Odometry a planar pose; a Move the turn-then-drive twists."""
    assert camera_info_to_intrinsics(info_msg()) == CAMERA
    q = SimpleNamespace(
        x=0.0, y=0.0, z=math.sin(math.radians(30) / 2), w=math.cos(math.radians(30) / 2)
    )
    odometry = SimpleNamespace(pose=SimpleNamespace(pose=SimpleNamespace(
        position=SimpleNamespace(x=1.0, y=-2.0, z=0.0), orientation=q)))  # fmt: skip
    pose = odometry_to_pose(odometry)
    assert (pose.x, pose.y) == (1.0, -2.0)
    assert pose.yaw_deg == pytest.approx(30.0)
    twists = move_to_twists(Move(-90.0, 1.0), linear_speed=0.25, angular_speed=0.5)
    assert twists[0].angular_z == -0.5
    assert twists[0].duration_s == pytest.approx(math.pi / 2 / 0.5)
    assert (twists[1].linear_x, twists[1].duration_s) == (0.25, 4.0)
    assert (twists[-1].linear_x, twists[-1].angular_z) == (0.0, 0.0)
    with pytest.raises(InvalidInputError, match="speed"):
        move_to_twists(Move(0.0, 1.0), linear_speed=0.0)


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
def test_a_recorded_bag_replays_as_views_at_the_walls_distance(tmp_path, storage):
    """A bag written by rosbags (real CDR serialisation), read back: the describer finds the wall
    at 2 m in every frame."""
    frames = [scenes.render(WALL, CAMERA)] * 3
    write_bag(tmp_path / "bag", frames, storage)
    replayed = list(read_depth_bag(tmp_path / "bag", "/camera/depth/image_rect_raw",
                                   "/camera/depth/camera_info"))  # fmt: skip
    assert len(replayed) == 3
    stamps = [t for t, _ in replayed]
    assert stamps == sorted(stamps)
    for _, view in replayed:
        scan = column_distances(view)
        assert scan.distance_m[CAMERA.width // 2] == pytest.approx(2.0, abs=0.01)
        assert "If you go forward, obstacle appears at 2." in describe_frontal([view]).text
    with pytest.raises(InvalidInputError, match="no topic"):
        list(read_depth_bag(tmp_path / "bag", "/nope", "/camera/depth/camera_info"))


def test_describe_bag_on_the_command_line(tmp_path):
    """`fastsmartway describe --bag ... --plot` prints the sentences over time and draws the plot."""
    write_bag(tmp_path / "bag", [scenes.render(WALL, CAMERA)] * 2)
    done = subprocess.run(
        [sys.executable, "-m", "fastsmartway.cli", "describe", "--bag", str(tmp_path / "bag"),
         "--depth-topic", "/camera/depth/image_rect_raw", "--info-topic", "/camera/depth/camera_info",
         "--plot", str(tmp_path / "plot.png")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("t = ") == 2
    assert "If you go forward, obstacle appears at 2." in done.stdout
    from PIL import Image

    with Image.open(tmp_path / "plot.png") as image:
        assert image.size == (760, 380)


DEPTH_TOPIC, INFO_TOPIC = "/camera/depth/image_rect_raw", "/camera/depth/camera_info"


def _write_custom_bag(path, messages):
    """A bag of ``messages``: (topic, msgtype, message) each, written in order."""
    with Writer(path, version=9) as writer:
        connections = {}
        for i, (topic, msgtype, msg) in enumerate(messages):
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=TYPES)
            writer.write(connections[topic], 10**9 + i, TYPES.serialize_cdr(msg, msgtype))


def _compressed():
    CompressedImage = TYPES.types["sensor_msgs/msg/CompressedImage"]
    return CompressedImage(header=_header(0), format="png", data=np.zeros(4, np.uint8))


def _bag_cases(tmp_path):
    wall = scenes.render(WALL, CAMERA)
    image, info = "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo"
    other = Intrinsics.from_hfov(32, 24, 90.0)
    return {
        "compressed depth": ([(INFO_TOPIC, info, info_msg()),
                              (DEPTH_TOPIC, "sensor_msgs/msg/CompressedImage", _compressed())],
                             rf"{DEPTH_TOPIC} carries sensor_msgs/msg/CompressedImage; expected sensor_msgs/msg/Image"),
        "image on the info topic": ([(INFO_TOPIC, image, depth_msg(wall)), (DEPTH_TOPIC, image, depth_msg(wall))],
                                    rf"{INFO_TOPIC} carries sensor_msgs/msg/Image; expected sensor_msgs/msg/CameraInfo"),
        "encoding": ([(INFO_TOPIC, info, info_msg()), (DEPTH_TOPIC, image, _with_encoding(depth_msg(wall), "8UC3"))],
                     rf"{DEPTH_TOPIC} at \d+ ns: sensor_msgs/Image: depth encoding '8UC3'"),
        "size": ([(INFO_TOPIC, info, info_msg(other)), (DEPTH_TOPIC, image, depth_msg(wall))],
                 rf"{DEPTH_TOPIC} at \d+ ns: a 64x48 depth image, but the CameraInfo on {INFO_TOPIC} is 32x24"),
    }  # fmt: skip


def _with_encoding(msg, encoding):
    import dataclasses

    return dataclasses.replace(msg, encoding=encoding)


@pytest.mark.parametrize(
    "case", ["compressed depth", "image on the info topic", "encoding", "size"]
)
def test_every_bag_problem_is_one_line_naming_the_bag_and_topic(tmp_path, capsys, case):
    """Message types are checked before reading; conversions name the bag, topic and time; the
    command line prints one line and exits 2 (these were tracebacks, or lines naming neither)."""
    from fastsmartway import cli

    messages, problem = _bag_cases(tmp_path)[case]
    bag = tmp_path / "bag"
    _write_custom_bag(bag, messages)
    with pytest.raises(InvalidInputError, match=problem) as caught:
        list(read_depth_bag(bag, DEPTH_TOPIC, INFO_TOPIC))
    assert str(caught.value).startswith(str(bag))
    assert cli.main(["describe", "--bag", str(bag), "--depth-topic", DEPTH_TOPIC,
                     "--info-topic", INFO_TOPIC]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert str(bag) in err[0]


def test_a_corrupt_sqlite_bag_is_a_dataset_error_naming_it(tmp_path, capsys):
    """Pages overwritten with noise, one 4 KB block at a time across the file: wherever the
    damage is found (opening, reading: apsw's CorruptError, deserialising), it is one
    DatasetError naming the bag (reading errors were tracebacks); the command line prints one
    line and exits 2."""
    import random

    from fastsmartway import cli
    from fastsmartway.errors import DatasetError

    bag = tmp_path / "bag"
    write_bag(bag, [scenes.render(WALL, CAMERA)] * 40)
    (database,) = bag.glob("*.db3")
    original = database.read_bytes()
    noise = random.Random(0)
    found = {"open": 0, "read": 0}
    problems, last_broken = [], None
    for offset in range(4096, len(original) - 4096, 2048 + 50):
        raw = bytearray(original)
        raw[offset : offset + 4096] = noise.randbytes(4096)
        database.write_bytes(bytes(raw))
        try:
            list(read_depth_bag(bag, DEPTH_TOPIC, INFO_TOPIC))
        except DatasetError as err:
            problems.append(str(err))
            last_broken = bytes(raw)
    assert all(problem.startswith(f"{bag}: ") for problem in problems)
    for problem in problems:
        found["open" if "not a readable" in problem else "read"] += 1
    assert found["open"] > 0
    assert found["read"] > 0  # damage found only while reading messages is covered too
    database.write_bytes(last_broken)
    assert cli.main(["describe", "--bag", str(bag), "--depth-topic", DEPTH_TOPIC,
                     "--info-topic", INFO_TOPIC]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert str(bag) in err[0]
