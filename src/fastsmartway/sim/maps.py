"""Top-down PNG maps of an episode, drawn with Pillow: the built-in simulator's scene, or
habitat's navigable area from an :class:`~fastsmartway.topdown.EpisodeMap`."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from typing import IO, TYPE_CHECKING, Any, Protocol

import numpy as np

from ..episode import Vec3, habitat_to_world
from .scene import Scene
from .shapes import main_colour, room_colour
from .simulator import PALETTE

if TYPE_CHECKING:
    from ..topdown import EpisodeMap, TopDownView

__all__ = ["Labeller", "draw_categories", "draw_episode_map", "draw_map", "font", "nice_step"]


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


class Labeller:
    """Places text labels on a drawing so that no two overlap: each label goes at its anchor or,
    when that box is taken, at the nearest free spot on rings around it (up to ``reach`` px);
    one that finds no free spot is left out and counted in :attr:`dropped`."""

    def __init__(self, draw: Any, area: tuple[int, int, int, int], reach: int = 60) -> None:
        self.draw, self.area, self.reach = draw, area, reach
        self.placed: list[tuple[float, float, float, float]] = []
        self.dropped: list[str] = []

    def _free(self, box: tuple[float, float, float, float]) -> bool:
        x0, y0, x1, y1 = box
        left, top, right, bottom = self.area
        if x0 < left or y0 < top or x1 > right or y1 > bottom:
            return False
        return all(x1 <= a0 or a1 <= x0 or y1 <= b0 or b1 <= y0 for a0, b0, a1, b1 in self.placed)

    def add(self, xy: tuple[float, float], text: str, **kw: Any) -> bool:
        """Draw ``text`` centred on ``xy`` or as near it as is free; False if it was left out."""
        face = kw["font"]
        kw.setdefault("stroke_width", 1)  # a light halo: legible over walls and furniture
        kw.setdefault("stroke_fill", (255, 255, 255))
        left, top, right, bottom = self.draw.textbbox(
            (0, 0), text, font=face, stroke_width=kw["stroke_width"]
        )
        w, h = right - left + 2, bottom - top + 2
        for dx, dy in _ring_offsets(self.reach, max(4, h // 2)):
            x = xy[0] - w / 2 + dx
            y = xy[1] - h / 2 + dy
            box = (x, y, x + w, y + h)
            if self._free(box):
                self.placed.append(box)
                self.draw.text((x + 1 - left, y + 1 - top), text, **kw)
                return True
        self.dropped.append(text)
        return False


def _ring_offsets(reach: int, step: int) -> list[tuple[int, int]]:
    """(0, 0), then points on squares of growing radius, nearest first."""
    out = [(0, 0)]
    for r in range(step, reach + 1, step):
        ring = [(dx, dy) for dx in range(-r, r + 1, step) for dy in range(-r, r + 1, step)
                if max(abs(dx), abs(dy)) >= r - step + 1]  # fmt: skip
        out += sorted(ring, key=lambda d: d[0] ** 2 + d[1] ** 2)
    return out


class _Overlay(Protocol):
    """What the paths drawn over a map need: an :class:`~fastsmartway.episode.Episode` or an
    :class:`~fastsmartway.topdown.EpisodeMap` (habitat's frame)."""

    @property
    def start_position(self) -> Vec3: ...
    @property
    def goal_position(self) -> Vec3: ...
    @property
    def goal_radius(self) -> float | None: ...
    @property
    def reference_path(self) -> tuple[Vec3, ...]: ...


MAX_CANVAS_PX = 4096
"""The longest side of a drawn map's world area, in pixels (the scale shrinks to fit)."""


class _Canvas:
    """A white map of the world rectangle ``bounds`` with a margin, a title band above and a
    legend band below; ``px`` places a world point."""

    def __init__(self, bounds: tuple[float, float, float, float], pixels_per_m: int,
                 legend: Sequence[LegendItem], background: tuple[int, int, int] = (255, 255, 255),
                 ) -> None:  # fmt: skip
        from PIL import Image, ImageDraw

        self.x0, self.y0, self.x1, self.y1 = bounds
        self.margin, self.band = 0.5, 28
        extent = max(self.x1 - self.x0, self.y1 - self.y0) + 2 * self.margin
        self.ppm = min(pixels_per_m, MAX_CANVAS_PX / extent)  # a far point makes it coarser
        self.small, self.big = font(11), font(14)
        self.width = max(1, int((self.x1 - self.x0 + 2 * self.margin) * self.ppm))
        self.legend = _legend_layout(legend, self.width, self.small)
        rows = 1 + max((row for _, row, _ in self.legend), default=-1)
        self.legend_h = 6 + rows * LEGEND_ROW if rows else 0
        self.height = max(1, int((self.y1 - self.y0 + 2 * self.margin) * self.ppm)) + self.band
        self.height += self.legend_h
        self.image = Image.new("RGB", (self.width, self.height), background)
        self.draw = ImageDraw.Draw(self.image)

    def px(self, x: float, y: float) -> tuple[float, float]:
        return ((x - self.x0 + self.margin) * self.ppm,
                self.band + (self.y1 + self.margin - y) * self.ppm)  # fmt: skip

    @property
    def map_area(self) -> tuple[int, int, int, int]:
        """The drawing's pixels between the title band and the legend: left, top, right, bottom."""
        return (2, self.band + 2, self.width - 2, self.height - self.legend_h - 2)

    @property
    def size(self) -> tuple[int, int]:
        return (self.width, self.height)

    def paths(self, episode: _Overlay | None, agent_path: Sequence[tuple[float, float]]) -> None:
        """The episode's reference, start and goal, then the agent's path and stop point."""
        if episode is not None:
            _draw_episode(self.draw, self.px, episode, self.ppm)
        if agent_path:
            points = [self.px(*p) for p in agent_path]
            if len(points) > 1:
                self.draw.line(points, fill=(30, 80, 220), width=3)
            ex, ey = points[-1]
            self.draw.rectangle([ex - 6, ey - 6, ex + 6, ey + 6], outline=(30, 80, 220), width=3)

    def save(self, path: str | os.PathLike[str] | IO[bytes], title: str | None) -> None:
        """The title band (with a scale bar where it fits) and the legend, then the PNG."""
        draw, width = self.draw, self.width
        draw.rectangle([0, 0, width, self.band], fill=(32, 48, 60))
        heading = title or "fastsmartway map"
        draw.text((8, 6), heading, font=self.big, fill=(255, 255, 255))
        if draw.textlength(heading, font=self.big) + 2.5 * self.ppm + 60 < width:  # room for it
            _scale_bar(draw, width, self.ppm, self.small)
        if self.legend:
            _legend(
                draw, width, self.height - self.legend_h, self.legend_h, self.small, self.legend
            )
        self.image.save(path if hasattr(path, "write") else os.fspath(path), format="PNG")


def draw_map(
    scene: Scene,
    path: str | os.PathLike[str] | IO[bytes],
    *,
    episode: _Overlay | None = None,
    agent_path: Sequence[tuple[float, float]] = (),
    pixels_per_m: int = 40,
    title: str | None = None,
    legend: bool = True,
) -> None:
    """Rooms (floor colours and names), walls, furniture, the reference path (green), the agent's
    path (blue), start (circle), goal (cross) with its success radius, and stop point (square);
    a title band (``title``, e.g. the outcome), a legend (``legend``) and a scale bar; labels never
    clipped. ``path`` is a file name or a binary file the PNG is written to."""
    canvas = _Canvas(scene.bounds, pixels_per_m, LEGEND if legend else ())
    draw, px, small = canvas.draw, canvas.px, canvas.small
    for room in scene.rooms:
        colour = tuple(int(c) for c in PALETTE[room_colour(room.type)])
        draw.rectangle([px(room.x0, room.y1), px(room.x1, room.y0)], fill=colour)
    for wall in scene.walls:
        draw.rectangle([px(wall.x0, wall.y1), px(wall.x1, wall.y0)], fill=(30, 30, 30))
    for piece in scene.furniture:
        colour = tuple(int(c) for c in PALETTE[main_colour(piece.label)])
        draw.rectangle(
            [px(piece.x0, piece.y1), px(piece.x1, piece.y0)], fill=colour, outline=(60, 60, 60)
        )
    canvas.paths(episode, agent_path)
    labels = Labeller(draw, canvas.map_area)
    for room in scene.rooms:
        labels.add(px(*room.centre), room.name, font=small, fill=(40, 40, 40))
    for piece in scene.furniture:
        labels.add(px(*piece.centre), piece.label, font=small, fill=(0, 0, 0))
    canvas.save(path, title)


NAVIGABLE, OUTSIDE = (250, 250, 250), (196, 198, 204)
"""Habitat maps' colours: the navmesh's floor and everything else."""


def draw_episode_map(
    episode_map: EpisodeMap,
    path: str | os.PathLike[str] | IO[bytes],
    *,
    agent_path: Sequence[tuple[float, float]] | None = None,
    pixels_per_m: int = 40,
    title: str | None = None,
    legend: bool = True,
    margin_m: float = 2.0,
) -> None:
    """A habitat episode's map: the navigable area (habitat's top-down view of the navmesh, when
    the map has one) around the episode, ``margin_m`` beyond its start, goal and paths, with the
    same overlays, title, legend and scale bar as :func:`draw_map`. ``agent_path`` (world
    ``(X, Y)`` points) replaces the map's own dense path (the path so far, on a step's map)."""
    if agent_path is None:
        agent_path = [habitat_to_world(p)[:2] for p in episode_map.path]
    points = episode_map.world_points() + list(agent_path)
    gx, gy = habitat_to_world(episode_map.goal_position)[:2]
    radius = episode_map.goal_radius or 3.0  # the circle drawn around the goal stays whole
    xs = [p[0] for p in points] + [gx - radius, gx + radius]
    ys = [p[1] for p in points] + [gy - radius, gy + radius]
    bounds = (min(xs) - margin_m, min(ys) - margin_m, max(xs) + margin_m, max(ys) + margin_m)
    view = episode_map.view
    items = (*LEGEND, ("swatch", NAVIGABLE, "navigable")) if view is not None else LEGEND
    canvas = _Canvas(bounds, pixels_per_m, items if legend else (),
                     OUTSIDE if view is not None else NAVIGABLE)  # fmt: skip
    if view is not None:
        _paste_view(canvas, view)
    canvas.paths(episode_map, agent_path)
    canvas.save(path, title)


def _paste_view(canvas: _Canvas, view: TopDownView) -> None:
    """The part of ``view`` inside the canvas, scaled to it (one sample: one square cell)."""
    from PIL import Image

    grid, (gx0, _, _, gy1) = view.world_image()
    m = view.meters_per_pixel
    left, top = canvas.x0 - canvas.margin, canvas.y1 + canvas.margin
    right, bottom = canvas.x1 + canvas.margin, canvas.y0 - canvas.margin
    c0, c1 = max(0, math.floor((left - gx0) / m)), min(grid.shape[1], math.ceil((right - gx0) / m))
    r0, r1 = max(0, math.floor((gy1 - top) / m)), min(grid.shape[0], math.ceil((gy1 - bottom) / m))
    if c1 <= c0 or r1 <= r0:
        return
    colours = np.asarray([OUTSIDE, NAVIGABLE], dtype=np.uint8)
    part = colours[grid[r0:r1, c0:c1].astype(np.intp)]
    tile = Image.fromarray(np.ascontiguousarray(part, dtype=np.uint8), "RGB")
    x, y = canvas.px(gx0 + c0 * m, gy1 - r0 * m)
    w = max(1, round((c1 - c0) * m * canvas.ppm))
    h = max(1, round((r1 - r0) * m * canvas.ppm))
    canvas.image.paste(tile.resize((w, h), Image.Resampling.NEAREST), (round(x), round(y)))


def _draw_episode(draw: Any, px: Any, episode: _Overlay, pixels_per_m: float) -> None:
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


LegendItem = tuple[str, tuple[int, int, int], str]
"""A legend entry: its symbol's kind, colour and text."""

LEGEND: tuple[LegendItem, ...] = (
    ("line", (40, 170, 60), "reference path"), ("line", (30, 80, 220), "agent path"),
    ("start", (0, 0, 0), "start"), ("goal", (200, 30, 30), "goal, success radius"),
    ("stop", (30, 80, 220), "stop"),
)  # fmt: skip
LEGEND_ROW = 24
"""The height of one row of the legend band (px)."""


def _legend_layout(
    items: Sequence[LegendItem], width: int, face: Any
) -> list[tuple[float, int, LegendItem]]:
    """Each item's ``x`` and row: left to right, wrapping to a new row where the next item
    would pass the right edge (never clipped)."""
    placed, x, row = [], 8.0, 0
    for item in items:
        span = 22 + face.getlength(item[2])
        if x > 8.0 and x + span > width - 4:
            x, row = 8.0, row + 1
        placed.append((x, row, item))
        x += span + 8
    return placed


def _legend(draw: Any, width: int, top: int, height: int, face: Any, placed: Sequence[Any]) -> None:
    """The legend's symbols along the bottom band (``height`` px from ``top``), as laid out by
    :func:`_legend_layout`."""
    draw.rectangle([0, top, width, top + height], fill=(245, 245, 245))
    for x, row, (kind, colour, text) in placed:
        y = top + 3 + row * LEGEND_ROW + LEGEND_ROW / 2
        if kind == "line":
            draw.line([x, y, x + 18, y], fill=colour, width=3)
        elif kind == "start":
            draw.ellipse([x + 3, y - 6, x + 15, y + 6], outline=colour, width=2)
        elif kind == "goal":
            draw.line([x + 3, y - 6, x + 15, y + 6], fill=colour, width=3)
            draw.line([x + 3, y + 6, x + 15, y - 6], fill=colour, width=3)
        elif kind == "swatch":
            draw.rectangle([x + 3, y - 6, x + 15, y + 6], fill=colour, outline=(90, 90, 90))
        else:
            draw.rectangle([x + 3, y - 6, x + 15, y + 6], outline=colour, width=2)
        draw.text((x + 22, y - 7), text, font=face, fill=(30, 30, 30))


def _scale_bar(draw: Any, width: int, pixels_per_m: float, face: Any) -> None:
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


def draw_categories(path: str | os.PathLike[str] | IO[bytes], size_px: int = 160) -> None:
    """A sheet of every furniture category as the model sees it: one piece against the far
    wall of a room of a type that holds it, seen from 2.6 m at the robot's camera height, its
    name under each view (docs/simulator.md, "What the model sees")."""
    from PIL import Image, ImageDraw

    from .scene import FURNITURE, ROOM_FURNITURE, Box, Room
    from .simulator import Simulator

    columns, caption = 5, 18
    rows = -(-len(FURNITURE) // columns)
    sheet = Image.new("RGB", (columns * (size_px + 6) + 6, rows * (size_px + caption + 6) + 6),
                      (255, 255, 255))  # fmt: skip
    draw, face = ImageDraw.Draw(sheet), font(13)
    for k, label in enumerate(FURNITURE):
        kind = next(t for t, held in ROOM_FURNITURE.items() if label in held)
        long_side, short_side, height = FURNITURE[label]
        piece = Box(
            label, 3.0 - long_side / 2, 4.88 - short_side, 3.0 + long_side / 2, 4.88, 0.0, height
        )
        walls = tuple(Box("wall", *w) for w in ((-0.1, -0.1, 6.1, 0.0), (-0.1, 4.9, 6.1, 5.0),
                                                (-0.1, 0.0, 0.0, 4.9), (6.0, 0.0, 6.1, 4.9)))  # fmt: skip
        world = Simulator(
            Scene((Room(kind, kind, 0.0, 0.0, 6.0, 4.9),), walls, (piece,)), guard=None
        )
        world.place(3.0, 4.88 - short_side - 2.6, 90.0)
        _, _, shade, colour = world.render(90.0, size_px)
        depth = world.render(90.0, size_px)[0]
        image = Image.fromarray(world.rgb(colour, shade, depth))
        x, y = 6 + (k % columns) * (size_px + 6), 6 + (k // columns) * (size_px + caption + 6)
        sheet.paste(image, (x, y))
        width = draw.textlength(label, font=face)
        draw.text((x + (size_px - width) / 2, y + size_px + 2), label, font=face, fill=(0, 0, 0))
    if isinstance(path, (str, os.PathLike)):
        sheet.save(os.fspath(path), format="PNG")
    else:
        sheet.save(path, format="PNG")
