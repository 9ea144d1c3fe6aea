"""A top-down PNG map of an episode, drawn with Pillow."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import IO, Any

from ..episode import Episode, habitat_to_world
from .scene import LABELS, ROOM_TYPES, Scene
from .simulator import N_LABELS, PALETTE

__all__ = ["draw_map", "font", "nice_step"]


_FONTS = ("DejaVuSans.ttf", "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
          "LiberationSans-Regular.ttf", "Arial.ttf")  # fmt: skip
"""Fonts tried first: legible spaces at small sizes (Pillow's bundled one squeezes them)."""


def font(size: int = 12) -> Any:
    """A sans-serif TrueType font at ``size`` px: DejaVu Sans or another common one when the
    system has it, else Pillow's bundled font (its bitmap font only where FreeType is missing)."""
    from PIL import ImageFont

    for name in _FONTS:
        try:
            return ImageFont.truetype(name, size)
        except OSError:
            continue
    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError, ImportError):
        return ImageFont.load_default()


def nice_step(span: float, ticks: int = 5) -> float:
    """A round tick spacing (1, 2 or 5 times a power of ten) giving about ``ticks`` ticks."""
    raw = max(span, 1e-9) / ticks
    power = 10.0 ** math.floor(math.log10(raw))
    return next(m * power for m in (1.0, 2.0, 5.0, 10.0) if m * power >= raw)


def _label(draw: Any, xy: tuple[float, float], text: str, size: tuple[int, int], **kw: Any) -> None:
    """Text centred on ``xy``, moved inside the image when it would be clipped."""
    face = kw.pop("font")
    left, top, right, bottom = draw.textbbox((0, 0), text, font=face)
    w, h = right - left, bottom - top
    x = min(max(2.0, xy[0] - w / 2), size[0] - w - 2.0)
    y = min(max(2.0, xy[1] - h / 2), size[1] - h - 2.0)
    draw.text((x, y), text, font=face, **kw)


def draw_map(
    scene: Scene,
    path: str | os.PathLike[str] | IO[bytes],
    *,
    episode: Episode | None = None,
    agent_path: Sequence[tuple[float, float]] = (),
    pixels_per_m: int = 40,
    title: str | None = None,
    legend: bool = True,
) -> None:
    """Rooms (floor colours and names), walls, furniture, the reference path (green), the agent's
    path (blue), start (circle), goal (cross) with its success radius, and stop point (square);
    a title band (``title``, e.g. the outcome), a legend (``legend``) and a scale bar; labels never
    clipped. ``path`` is a file name or a binary file the PNG is written to."""
    from PIL import Image, ImageDraw

    x0, y0, x1, y1 = scene.bounds
    margin, band, legend_h = 0.5, 28, 30 if legend else 0
    width = int((x1 - x0 + 2 * margin) * pixels_per_m)
    height = int((y1 - y0 + 2 * margin) * pixels_per_m) + band + legend_h

    def px(x: float, y: float) -> tuple[float, float]:
        return ((x - x0 + margin) * pixels_per_m, band + (y1 + margin - y) * pixels_per_m)

    image = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(image)
    small, big = font(11), font(14)
    size = (width, height)
    for room in scene.rooms:
        colour = tuple(int(c) for c in PALETTE[N_LABELS + ROOM_TYPES.index(room.type)])
        draw.rectangle([px(room.x0, room.y1), px(room.x1, room.y0)], fill=colour)
    for wall in scene.walls:
        draw.rectangle([px(wall.x0, wall.y1), px(wall.x1, wall.y0)], fill=(30, 30, 30))
    for piece in scene.furniture:
        colour = tuple(int(c) for c in PALETTE[LABELS.index(piece.label)])
        draw.rectangle(
            [px(piece.x0, piece.y1), px(piece.x1, piece.y0)], fill=colour, outline=(60, 60, 60)
        )
    for room in scene.rooms:
        _label(draw, px(*room.centre), room.name, size, font=small, fill=(40, 40, 40))
    for piece in scene.furniture:
        _label(draw, px(*piece.centre), piece.label, size, font=small, fill=(0, 0, 0))
    if episode is not None:
        _draw_episode(draw, px, episode, pixels_per_m)
    if agent_path:
        points = [px(*p) for p in agent_path]
        if len(points) > 1:
            draw.line(points, fill=(30, 80, 220), width=3)
        ex, ey = points[-1]
        draw.rectangle([ex - 6, ey - 6, ex + 6, ey + 6], outline=(30, 80, 220), width=3)
    draw.rectangle([0, 0, width, band], fill=(32, 48, 60))
    heading = title or "fastsmartway map"
    draw.text((8, 6), heading, font=big, fill=(255, 255, 255))
    if draw.textlength(heading, font=big) + 2.5 * pixels_per_m + 60 < width:  # room for it
        _scale_bar(draw, width, pixels_per_m, small)
    if legend:
        _legend(draw, width, height - legend_h, pixels_per_m, small)
    image.save(path if hasattr(path, "write") else os.fspath(path), format="PNG")


def _draw_episode(draw: Any, px: Any, episode: Episode, pixels_per_m: int) -> None:
    reference = [px(*habitat_to_world(p)[:2]) for p in episode.reference_path]
    if len(reference) > 1:
        draw.line(reference, fill=(40, 170, 60), width=4)
    sx, sy = px(*habitat_to_world(episode.start_position)[:2])
    draw.ellipse([sx - 7, sy - 7, sx + 7, sy + 7], outline=(0, 0, 0), width=3)
    gx, gy = px(*habitat_to_world(episode.goal_position)[:2])
    draw.line([gx - 9, gy - 9, gx + 9, gy + 9], fill=(200, 30, 30), width=4)
    draw.line([gx - 9, gy + 9, gx + 9, gy - 9], fill=(200, 30, 30), width=4)
    radius = (episode.goal_radius or 3.0) * pixels_per_m
    draw.ellipse([gx - radius, gy - radius, gx + radius, gy + radius], outline=(200, 30, 30))


def _legend(draw: Any, width: int, top: int, pixels_per_m: int, face: Any) -> None:
    """The legend's symbols and a scale bar along the bottom band."""
    draw.rectangle([0, top, width, top + 30], fill=(245, 245, 245))
    y = top + 15
    x = 8.0
    items = (("line", (40, 170, 60), "reference path"), ("line", (30, 80, 220), "agent path"),
             ("start", (0, 0, 0), "start"), ("goal", (200, 30, 30), "goal, success radius"),
             ("stop", (30, 80, 220), "stop"))  # fmt: skip
    for kind, colour, text in items:
        if kind == "line":
            draw.line([x, y, x + 18, y], fill=colour, width=3)
        elif kind == "start":
            draw.ellipse([x + 3, y - 6, x + 15, y + 6], outline=colour, width=2)
        elif kind == "goal":
            draw.line([x + 3, y - 6, x + 15, y + 6], fill=colour, width=3)
            draw.line([x + 3, y + 6, x + 15, y - 6], fill=colour, width=3)
        else:
            draw.rectangle([x + 3, y - 6, x + 15, y + 6], outline=colour, width=2)
        draw.text((x + 22, y - 7), text, font=face, fill=(30, 30, 30))
        x += 30 + draw.textlength(text, font=face)


def _scale_bar(draw: Any, width: int, pixels_per_m: int, face: Any) -> None:
    """A 1 m (2 m on a wide map) bar at the right of the title band."""
    metres = 1.0 if width < 12 * pixels_per_m else 2.0
    bar, right, y = metres * pixels_per_m, width - 10, 16
    white = (255, 255, 255)
    draw.line([right - bar, y, right, y], fill=white, width=3)
    for end in (right - bar, right):
        draw.line([end, y - 5, end, y + 3], fill=white, width=2)
    label = f"{metres:g} m"
    draw.text((right - bar - 8 - draw.textlength(label, font=face), y - 8), label, font=face,
              fill=white)  # fmt: skip
