"""ROS 2 messages as the package's types, without a ROS install (``docs/robots.md``).

Pure conversions that read the fields of ROS 2 messages as ``rosbags`` (or ``rclpy``)
deserialises them: ``sensor_msgs/Image`` (``16UC1`` millimetres, ``32FC1`` metres, ``rgb8``,
``bgr8``), ``sensor_msgs/CameraInfo`` to :class:`~fastsmartway.Intrinsics`,
``nav_msgs/Odometry`` to :class:`~fastsmartway.Pose`, and a :class:`~fastsmartway.Move` to the
``geometry_msgs/Twist`` segments a velocity-driven base executes. :func:`read_depth_bag` replays
a rosbag2 or MCAP recording's depth topic as :class:`~fastsmartway.View` s with the real
``rosbags`` reader (the optional extra ``fastsmartway[ros]``). A live ROS 2 node is not part of
the package (``rclpy`` cannot be installed here); one would be a thin layer over these.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from .._checks import non_negative
from ..camera import Intrinsics, View
from ..errors import InvalidInputError
from ..protocols import Move, Pose

__all__ = [
    "TwistSegment",
    "camera_info_to_intrinsics",
    "depth_image_to_array",
    "move_to_twists",
    "odometry_to_pose",
    "read_depth_bag",
    "rgb_image_to_array",
]

_DEPTH = {"16UC1": (np.uint16, 0.001), "mono16": (np.uint16, 0.001), "32FC1": (np.float32, None)}


def _pixels(msg: Any, dtype: Any, channels: int) -> npt.NDArray[Any]:
    """The image's pixels as an (H, W[, C]) array, honouring ``step`` and ``is_bigendian``."""
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    kind = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    data = np.frombuffer(
        bytes(msg.data) if not isinstance(msg.data, np.ndarray) else msg.data.tobytes(), np.uint8
    )
    row = width * channels * kind.itemsize
    if height <= 0 or width <= 0 or step < row or data.size < step * height:
        raise InvalidInputError(
            f"sensor_msgs/Image: {width}x{height} {msg.encoding} with step {step} does not fit "
            f"{data.size} bytes of data"
        )
    rows = data[: step * height].reshape(height, step)[:, :row]
    array = np.ascontiguousarray(rows).view(kind).reshape(height, width, channels)
    array = array.astype(np.dtype(dtype))
    out: npt.NDArray[Any] = array[..., 0] if channels == 1 else array
    return out


def depth_image_to_array(msg: Any) -> tuple[npt.NDArray[Any], float | None]:
    """A depth ``sensor_msgs/Image``: the array and its scale to metres.

    ``16UC1`` (and ``mono16``) are millimetres (scale 0.001, as REP-118); ``32FC1`` metres.

    Raises:
        InvalidInputError: another encoding, or data that does not fit the size.
    """
    encoding = str(msg.encoding)
    if encoding not in _DEPTH:
        raise InvalidInputError(
            f"sensor_msgs/Image: depth encoding {encoding!r}; expected 16UC1 (mm) or 32FC1 (m)"
        )
    dtype, scale = _DEPTH[encoding]
    return _pixels(msg, dtype, 1), scale


def rgb_image_to_array(msg: Any) -> npt.NDArray[np.uint8]:
    """A colour ``sensor_msgs/Image`` (``rgb8`` or ``bgr8``) as an (H, W, 3) uint8 RGB array.

    Raises:
        InvalidInputError: another encoding, or data that does not fit the size.
    """
    encoding = str(msg.encoding)
    if encoding not in ("rgb8", "bgr8"):
        raise InvalidInputError(
            f"sensor_msgs/Image: colour encoding {encoding!r}; expected rgb8 or bgr8"
        )
    pixels = _pixels(msg, np.uint8, 3)
    return np.ascontiguousarray(pixels[..., ::-1] if encoding == "bgr8" else pixels)


def camera_info_to_intrinsics(msg: Any) -> Intrinsics:
    """``sensor_msgs/CameraInfo`` to :class:`~fastsmartway.Intrinsics` (from ``k``, the
    rectified image's camera matrix row-major ``[fx, 0, cx, 0, fy, cy, 0, 0, 1]``).

    Raises:
        InvalidInputError: a matrix that is not 3x3 or has a non-positive focal length.
    """
    k = [float(v) for v in msg.k]
    if len(k) != 9:
        raise InvalidInputError(f"sensor_msgs/CameraInfo.k: expected 9 numbers, got {len(k)}")
    return Intrinsics(k[0], k[4], k[2], k[5], int(msg.width), int(msg.height))


def odometry_to_pose(msg: Any) -> Pose:
    """``nav_msgs/Odometry`` (REP-103: x forward, y left) to a planar :class:`~fastsmartway.Pose`:
    position x, y and the yaw of the orientation quaternion."""
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    return Pose(float(p.x), float(p.y), math.degrees(yaw))


@dataclass(frozen=True, slots=True)
class TwistSegment:
    """Hold ``linear_x`` m/s and ``angular_z`` rad/s (a ``geometry_msgs/Twist``) for ``duration_s``."""

    duration_s: float
    linear_x: float
    angular_z: float


def move_to_twists(
    move: Move, *, linear_speed: float = 0.2, angular_speed: float = 0.5
) -> list[TwistSegment]:
    """The velocity commands that execute ``move`` on a base driven by ``cmd_vel``: turn in
    place, then drive straight (each at the given speed), then a zero twist.

    Open loop: a stack with odometry should close the loop, and run the
    :class:`~fastsmartway.MotionGuard` while driving (``docs/safety.md``).

    Raises:
        InvalidInputError: speeds that are not positive.
    """
    if not isinstance(move, Move):
        raise InvalidInputError(f"move: expected a Move, got {type(move).__name__}")
    for name, value in (("linear_speed", linear_speed), ("angular_speed", angular_speed)):
        if non_negative(name, value, "per second") <= 0.0:
            raise InvalidInputError(f"{name}: expected a speed > 0, got {value!r}")
    segments = []
    turn = math.radians(move.turn_deg)
    if turn:
        segments.append(
            TwistSegment(abs(turn) / angular_speed, 0.0, math.copysign(angular_speed, turn))
        )
    if move.forward_m:
        segments.append(TwistSegment(move.forward_m / linear_speed, linear_speed, 0.0))
    segments.append(TwistSegment(0.0, 0.0, 0.0))
    return segments


_IMAGE, _INFO = "sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo"


def read_depth_bag(
    path: str | Path,
    depth_topic: str,
    info_topic: str,
    *,
    yaw_deg: float = 0.0,
    height_m: float = 1.25,
    pitch_deg: float = 0.0,
) -> Iterator[tuple[int, View]]:
    """Replay a rosbag2 (sqlite3 or MCAP) recording's depth images as views.

    Yields ``(timestamp_ns, View)`` for every depth message after the first
    ``CameraInfo`` on ``info_topic`` (the latest one applies to each image).

    Every error is one line naming the bag and the topic (docs/failures.md): the topics'
    message types are checked before any message is read (``sensor_msgs/msg/Image`` for
    depth, uncompressed; ``sensor_msgs/msg/CameraInfo``), and each image against the size of
    the CameraInfo that applies.

    Raises:
        InvalidInputError: ``rosbags`` is missing (the extra); a topic is not in the bag or
            carries another message type; an image of an unsupported encoding, or of another
            size than its CameraInfo.
        DatasetError: the bag cannot be opened or read (rosbags' own errors, a corrupt
            database), or a message does not deserialise.
    """
    reader = _open_bag(path)
    try:
        wanted = _bag_connections(path, reader, ((depth_topic, _IMAGE), (info_topic, _INFO)))
        intrinsics: Intrinsics | None = None
        for topic, timestamp, msg in _bag_messages(path, reader, wanted):
            where = f"{path}: {topic} at {timestamp} ns"
            try:
                if topic == info_topic:
                    intrinsics = camera_info_to_intrinsics(msg)
                    continue
                if intrinsics is None:
                    continue
                depth, scale = depth_image_to_array(msg)
            except InvalidInputError as err:
                raise InvalidInputError(f"{where}: {err}") from err
            if depth.shape != (intrinsics.height, intrinsics.width):
                raise InvalidInputError(
                    f"{where}: a {depth.shape[1]}x{depth.shape[0]} depth image, but the "
                    f"CameraInfo on {info_topic} is {intrinsics.width}x{intrinsics.height}: "
                    "expected the info topic of this image (the same size)"
                )
            yield int(timestamp), View(depth=depth, intrinsics=intrinsics, yaw_deg=yaw_deg,
                                       height_m=height_m, pitch_deg=pitch_deg, depth_scale=scale)  # fmt: skip
    finally:
        with contextlib.suppress(Exception):  # a reader that failed mid-read closes as it can
            reader.close()


def _open_bag(path: str | Path) -> Any:
    """An opened ``rosbags`` reader of the bag at ``path``."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError as err:
        raise InvalidInputError(
            "reading bags needs the optional package: pip install 'fastsmartway[ros]' (rosbags)"
        ) from err
    from ..errors import DatasetError

    try:
        reader = AnyReader([Path(path)], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as err:  # rosbags raises its own error types for a bad bag
        raise DatasetError(
            f"{path}: not a readable rosbag2 / MCAP recording: {type(err).__name__}: {err}"
        ) from err
    return reader


def _bag_connections(path: str | Path, reader: Any, topics: Any) -> list[Any]:
    """The connections of ``topics`` ((topic, message type) pairs), each checked to exist and
    to carry that type."""
    present = {c.topic: c.msgtype for c in reader.connections}
    for topic, msgtype in topics:
        if topic not in present:
            raise InvalidInputError(
                f"{path}: no topic {topic!r}; the bag has {', '.join(sorted(present))}"
            )
        if present[topic] != msgtype:
            raise InvalidInputError(
                f"{path}: topic {topic} carries {present[topic]}; expected {msgtype}"
                + (" (uncompressed depth)" if msgtype == _IMAGE else "")
            )
    names = {topic for topic, _ in topics}
    return [c for c in reader.connections if c.topic in names]


def _bag_messages(
    path: str | Path, reader: Any, wanted: list[Any]
) -> Iterator[tuple[str, int, Any]]:
    """(topic, timestamp, message) of ``wanted``; a read or deserialisation error, whatever
    rosbags or its database raises, is one DatasetError naming the bag and the topic(s)."""
    from ..errors import DatasetError

    topics = ", ".join(sorted({c.topic for c in wanted}))
    messages = reader.messages(connections=wanted)
    while True:
        try:
            item = next(messages, None)
        except Exception as err:  # sqlite3/apsw, MCAP and rosbags errors alike
            raise DatasetError(f"{path}: reading {topics}: {type(err).__name__}: {err}") from err
        if item is None:
            return
        connection, timestamp, raw = item
        try:
            msg = reader.deserialize(raw, connection.msgtype)
        except Exception as err:
            raise DatasetError(
                f"{path}: {connection.topic} at {timestamp} ns: a {connection.msgtype} that "
                f"does not deserialise: {type(err).__name__}: {err}"
            ) from err
        yield connection.topic, int(timestamp), msg
