"""``fastsmartway describe``: depth files or a ROS 2 bag to the spatial sentences."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from .common import CommandError

__all__ = ["MAX_DEPTH_FILE_BYTES", "MAX_DEPTH_PIXELS", "describe_parser", "run_describe"]


def describe_parser(commands: Any) -> None:
    de = commands.add_parser(
        "describe", help="spatial sentences from depth images (.npy or 16-bit .png)"
    )
    de.add_argument(
        "depth", nargs="*", help="depth images: .npy (metres) or 16-bit .png (with --depth-scale)"
    )
    de.add_argument("--bag", help="a rosbag2 folder or .mcap file to replay instead of images")
    de.add_argument("--depth-topic", help="with --bag: the sensor_msgs/Image depth topic")
    de.add_argument("--info-topic", help="with --bag: the sensor_msgs/CameraInfo topic")
    de.add_argument("--plot", help="with --bag: draw the five distances over time into this PNG")
    de.add_argument(
        "--yaw",
        type=float,
        action="append",
        help="yaw of each image, degrees CCW (repeat per image)",
    )
    de.add_argument(
        "--hfov", type=float, default=90.0, help="horizontal field of view, degrees (default 90)"
    )
    de.add_argument(
        "--depth-scale", type=float, help="metres per stored unit (0.001 for millimetre PNGs)"
    )
    de.add_argument(
        "--height", type=float, default=1.25, help="camera height above the floor, m (default 1.25)"
    )
    de.add_argument(
        "--pitch", type=float, default=0.0, help="camera pitch, degrees down (default 0)"
    )
    de.add_argument(
        "--panorama",
        action="store_true",
        help="one sentence per image instead of the five frontal ones",
    )


MAX_DEPTH_FILE_BYTES = 256 * 1024 * 1024


MAX_DEPTH_PIXELS = 64 * 1024 * 1024
"""The most pixels a depth image given to ``describe`` may declare (checked before decoding)."""


def _check_npy_header(file: Path) -> None:
    """Refuse an .npy whose header declares more than the file holds (or an absurd size),
    before numpy allocates anything."""
    import numpy as np

    try:
        with file.open("rb") as handle:
            version = np.lib.format.read_magic(handle)
            read = {
                (1, 0): np.lib.format.read_array_header_1_0,
                (2, 0): np.lib.format.read_array_header_2_0,
            }.get(version)
            if read is None:
                return  # a newer format: numpy's own reader checks it
            shape, _, dtype = read(handle)
            offset = handle.tell()
    except (ValueError, OSError, EOFError, SyntaxError):
        return  # not an .npy header at all (an .npz, garbage): numpy's reader says which
    declared = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
    if declared > file.stat().st_size - offset or declared > MAX_DEPTH_FILE_BYTES:
        raise CommandError(
            f"{file}: not a readable .npy array: its header declares shape {shape} "
            f"({declared} bytes) but the file holds {file.stat().st_size - offset}"
        )


def _load_depth(path: str, scale: float | None) -> Any:
    import numpy as np

    file = Path(path)
    if file.is_dir():
        raise CommandError(f"{path}: a folder; expected a depth image file (.npy or .png)")
    if not file.is_file():
        raise CommandError(f"{path}: no such file")
    if file.stat().st_size > MAX_DEPTH_FILE_BYTES:
        raise CommandError(f"{path}: over {MAX_DEPTH_FILE_BYTES} bytes; not a depth image")
    suffix = file.suffix.lower()
    if suffix == ".npy":
        _check_npy_header(file)
        try:
            array = np.load(file, allow_pickle=False)
        except (ValueError, OSError, EOFError) as err:
            raise CommandError(f"{path}: not a readable .npy array ({err})") from err
        if not isinstance(array, np.ndarray):  # an .npz archive saved under a .npy name
            raise CommandError(f"{path}: an .npz archive, expected one .npy array")
        return array, scale
    if suffix == ".png":
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(file) as image:  # reads the header only
                if image.width * image.height > MAX_DEPTH_PIXELS:
                    raise CommandError(
                        f"{path}: declares {image.width} x {image.height} pixels, over "
                        f"{MAX_DEPTH_PIXELS}; not a depth image"
                    )
                mode = image.mode
                array = np.array(image)
        except (UnidentifiedImageError, OSError, ValueError, Image.DecompressionBombError) as err:
            raise CommandError(f"{path}: not a readable PNG ({err})") from err
        if array.dtype != np.uint16 and mode not in ("I;16", "I"):
            raise CommandError(f"{path}: expected a 16-bit depth PNG, got mode {mode}")
        if scale is None:
            raise CommandError(f"{path}: a 16-bit PNG needs --depth-scale (0.001 for millimetres)")
        return array.astype(np.uint16), scale
    raise CommandError(f"{path}: expected a .npy or .png depth image")


def _describe_bag(args: argparse.Namespace) -> int:
    from ..describe import describe_frontal
    from ..robots.ros import read_depth_bag

    if not args.depth_topic or not args.info_topic:
        raise CommandError("--bag needs --depth-topic and --info-topic")
    rows = []
    start = None
    for stamp, view in read_depth_bag(args.bag, args.depth_topic, args.info_topic,
                                      height_m=args.height, pitch_deg=args.pitch):  # fmt: skip
        start = stamp if start is None else start
        description = describe_frontal([view])
        seconds = (stamp - start) / 1e9
        print(f"t = {seconds:.2f} s")
        for sentence in description.sentences:
            print(f"  {sentence}")
        rows.append((seconds, [d.distance_m for d in description.directions],
                     [d.label for d in description.directions]))  # fmt: skip
    if not rows:
        raise CommandError(f"{args.bag}: no depth image after a CameraInfo on {args.info_topic}")
    if args.plot:
        _plot_distances(rows, args.plot)
        print(f"Wrote {args.plot}")
    return 0


def _plot_distances(rows: list[Any], path: str) -> None:
    """The five frontal distances over time as a line chart (Pillow): axes with ticks and
    units, a title and a legend of the five directions."""
    from PIL import Image, ImageDraw

    from ..sim.maps import font, nice_step

    width, height = 760, 380
    left, right, top, bottom = 60, 190, 40, 44
    image = Image.new("RGB", (width, height), "white")
    draw = ImageDraw.Draw(image)
    face, big = font(11), font(13)
    t_end = max(rows[-1][0], 1e-9)
    d_top = max((d for _, ds, _ in rows for d in ds if d is not None), default=1.0) or 1.0
    colours = ["#1f77b4", "#2ca02c", "#000000", "#ff7f0e", "#d62728"]
    x1, y1 = width - right, height - bottom

    def xy(t: float, d: float) -> tuple[float, float]:
        return left + (x1 - left) * t / t_end, y1 - (y1 - top) * d / d_top

    draw.text((left, 8), f"Frontal distances over {t_end:.1f} s of the recording", font=big,
              fill="black")  # fmt: skip
    for value, horizontal in ((t_end, True), (d_top, False)):
        step = nice_step(value)
        for k in range(int(value / step + 1e-9) + 1):
            tick = k * step
            if horizontal:
                x, _ = xy(tick, 0.0)
                draw.line([(x, y1), (x, y1 + 4)], fill="gray")
                draw.text((x - 8, y1 + 6), f"{tick:g}", font=face, fill="black")
            else:
                _, y = xy(0.0, tick)
                draw.line([(left - 4, y), (x1, y)], fill="#e6e6e6")
                draw.text((left - 34, y - 6), f"{tick:g}", font=face, fill="black")
    draw.line([(left, y1), (x1, y1)], fill="gray")
    draw.line([(left, top), (left, y1)], fill="gray")
    draw.text(((left + x1) / 2 - 20, y1 + 22), "time (s)", font=face, fill="black")
    draw.text((left + 6, top - 4), "distance (m)", font=face, fill="black")
    for k, colour in enumerate(colours):
        points = [xy(t, ds[k]) for t, ds, _ in rows if ds[k] is not None]
        if len(points) > 1:
            draw.line(points, fill=colour, width=2)
        draw.line([(x1 + 14, top + 8 + 18 * k), (x1 + 32, top + 8 + 18 * k)], fill=colour, width=3)
        draw.text((x1 + 38, top + 2 + 18 * k), rows[0][2][k], font=face, fill=colour)
    image.save(path)


def run_describe(args: argparse.Namespace) -> int:
    from ..camera import Intrinsics, View
    from ..describe import describe_frontal, describe_panorama
    from ..errors import FastSmartWayError

    if args.bag:
        return _describe_bag(args)
    if not args.depth:
        raise CommandError(
            "give depth images (.npy / .png) or --bag with --depth-topic and --info-topic"
        )
    n = len(args.depth)
    if args.yaw:
        yaws = args.yaw
    elif n == 3:
        yaws = [30.0, 0.0, -30.0]
    elif n == 12 or args.panorama:
        yaws = [30.0 * i for i in range(n)]
    elif n == 1:
        yaws = [0.0]
    else:
        raise CommandError(
            f"give one --yaw per image for {n} images (3 default to 30 0 -30, 12 to 0..330)"
        )
    if len(yaws) != n:
        raise CommandError(f"{n} images but {len(yaws)} --yaw values")
    views = []
    for path, yaw in zip(args.depth, yaws, strict=True):
        depth, scale = _load_depth(path, args.depth_scale)
        if depth.ndim != 2 or depth.size == 0:
            raise CommandError(
                f"{path}: expected a non-empty 2-D depth image, got shape {depth.shape}"
            )
        try:
            k = Intrinsics.from_hfov(depth.shape[1], depth.shape[0], args.hfov)
            views.append(View(depth=depth, intrinsics=k, yaw_deg=yaw, height_m=args.height,
                              pitch_deg=args.pitch, depth_scale=scale))  # fmt: skip
        except FastSmartWayError as err:
            raise CommandError(f"{path}: {err}") from err
    description = describe_panorama(views) if args.panorama else describe_frontal(views)
    print(description.text)
    if not args.panorama:
        for note in _no_data_notes(description, views, args.hfov):
            print(f"note: {note}", file=sys.stderr)
    return 0


def _no_data_notes(description: Any, views: list[Any], hfov_deg: float) -> list[str]:
    """Why each frontal direction without data has none: no image looks there (a view covers
    its yaw +- the frontal crop, or half its field of view where that is narrower), or the
    images there have no valid depth in the obstacle band."""
    from ..describe import DescriberConfig

    half = min(hfov_deg / 2.0, DescriberConfig().frontal_crop_deg)
    covered = [(v.yaw_deg - half, v.yaw_deg + half) for v in views]
    notes = []
    for d in description.directions:
        if d.status != "no_data":
            continue
        low, high = d.azimuth_range_deg
        if any(a < high and low < b for a, b in covered):
            notes.append(f"'{d.label}': the image(s) looking there have no valid depth in the "
                         "obstacle band (0 / NaN pixels, or nothing between its heights)")  # fmt: skip
        else:
            yaws = ", ".join(f"{v.yaw_deg:g}" for v in views)
            notes.append(f"'{d.label}': no image looks there ({low:g} to {high:g} degrees); "
                         f"an image covers +-{half:g} degrees around its yaw (given: {yaws}), "
                         "so three images at yaws 30 0 -30 cover all five directions")  # fmt: skip
    return notes
