"""A top-down PNG map of an episode, drawn with Pillow."""

from __future__ import annotations

import os
from collections.abc import Sequence

from ..episode import Episode, habitat_to_world
from .scene import LABELS, ROOM_TYPES, Scene
from .simulator import N_LABELS, PALETTE

__all__ = ["draw_map"]


def draw_map(
    scene: Scene,
    path: str | os.PathLike[str],
    *,
    episode: Episode | None = None,
    agent_path: Sequence[tuple[float, float]] = (),
    pixels_per_m: int = 40,
) -> None:
    """Rooms (floor colours and names), walls, furniture, the reference path (green), the agent's
    path (blue), start (circle), goal (star-like cross) and stop point (square)."""
    from PIL import Image, ImageDraw

    x0, y0, x1, y1 = scene.bounds
    margin = 0.5
    width = int((x1 - x0 + 2 * margin) * pixels_per_m)
    height = int((y1 - y0 + 2 * margin) * pixels_per_m)

    def px(x: float, y: float) -> tuple[float, float]:
        return ((x - x0 + margin) * pixels_per_m, (y1 + margin - y) * pixels_per_m)

    image = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(image)
    for room in scene.rooms:
        colour = tuple(int(c) for c in PALETTE[N_LABELS + ROOM_TYPES.index(room.type)])
        draw.rectangle([px(room.x0, room.y1), px(room.x1, room.y0)], fill=colour)
        cx, cy = px(*room.centre)
        draw.text((cx - 3 * len(room.name), cy - 5), room.name, fill=(40, 40, 40))
    for wall in scene.walls:
        draw.rectangle([px(wall.x0, wall.y1), px(wall.x1, wall.y0)], fill=(30, 30, 30))
    for piece in scene.furniture:
        colour = tuple(int(c) for c in PALETTE[LABELS.index(piece.label)])
        draw.rectangle(
            [px(piece.x0, piece.y1), px(piece.x1, piece.y0)], fill=colour, outline=(60, 60, 60)
        )
        cx, cy = px(*piece.centre)
        draw.text((cx - 3 * len(piece.label), cy - 5), piece.label, fill=(0, 0, 0))
    if episode is not None:
        reference = [px(*habitat_to_world(p)[:2]) for p in episode.reference_path]
        if len(reference) > 1:
            draw.line(reference, fill=(40, 170, 60), width=4)
        sx, sy = px(*habitat_to_world(episode.start_position)[:2])
        draw.ellipse([sx - 7, sy - 7, sx + 7, sy + 7], outline=(0, 0, 0), width=3)
        gx, gy = px(*habitat_to_world(episode.goal_position)[:2])
        draw.line([gx - 9, gy - 9, gx + 9, gy + 9], fill=(200, 30, 30), width=4)
        draw.line([gx - 9, gy + 9, gx + 9, gy - 9], fill=(200, 30, 30), width=4)
        radius = (episode.goal_radius or 3.0) * pixels_per_m
        draw.ellipse(
            [gx - radius, gy - radius, gx + radius, gy + radius], outline=(200, 30, 30), width=1
        )
    if len(agent_path) > 1:
        points = [px(*p) for p in agent_path]
        draw.line(points, fill=(30, 80, 220), width=3)
        ex, ey = points[-1]
        draw.rectangle([ex - 6, ey - 6, ex + 6, ey + 6], outline=(30, 80, 220), width=3)
    image.save(os.fspath(path), format="PNG")
