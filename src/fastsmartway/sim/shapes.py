"""What furniture and rooms look like: each furniture category drawn as a few coloured boxes
(its silhouette), each room type with its own floor and wall colours (docs/simulator.md,
"What the model sees").

A piece of furniture stays one footprint box in the scene (collisions, the occupancy grid and
the ground-truth labels use it); only the renderer draws its parts. Parts are given in the
piece's own frame: ``u`` along its long side, ``v`` from its back (the side nearer its room's
wall) to its front, both 0..1, and heights in metres.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from .scene import FURNITURE, ROOM_TYPES, Box, Room

__all__ = [
    "COLOURS",
    "ROOM_COLOURS",
    "SHAPES",
    "colour_index",
    "colour_table",
    "main_colour",
    "parts_of",
    "room_colour",
]

COLOURS: dict[str, tuple[int, int, int]] = {
    "none": (0, 0, 0), "wall": (225, 222, 212), "ceiling": (245, 245, 240),
    "oak": (150, 105, 60), "walnut": (95, 62, 38), "pine": (200, 165, 110),
    "white": (245, 245, 242), "porcelain": (235, 238, 240), "steel": (170, 175, 180),
    "charcoal": (55, 55, 60), "black": (20, 20, 24), "screen": (30, 45, 80),
    "blanket": (60, 85, 165), "pillow": (240, 240, 235), "red": (165, 45, 45),
    "cushion": (190, 80, 70), "mustard": (200, 150, 50), "leaf": (45, 140, 55),
    "leaf dark": (30, 100, 40), "terracotta": (180, 90, 55), "water": (120, 180, 215),
    "book red": (170, 40, 40), "book blue": (40, 70, 150), "book green": (50, 120, 70),
    "glass": (25, 25, 30), "handle": (120, 120, 125),
}  # fmt: skip
"""The renderer's colours by name (RGB)."""

ROOM_COLOURS: dict[str, tuple[tuple[int, int, int], tuple[int, int, int]]] = {
    "bedroom": ((180, 150, 120), (205, 190, 215)), "kitchen": ((205, 205, 195), (230, 225, 170)),
    "living room": ((150, 110, 75), (215, 200, 175)), "bathroom": ((165, 200, 215), (200, 225, 230)),
    "hallway": ((130, 120, 110), (230, 220, 205)), "office": ((115, 125, 140), (185, 205, 190)),
    "dining room": ((170, 125, 90), (230, 195, 175)),
}  # fmt: skip
"""Floor and wall colour of each room type."""

Part = tuple[float, float, float, float, float, float, str]  # u0, u1, v0, v1, z0, z1, colour


def _legs(top: float, colour: str, inset: float = 0.04, size: float = 0.08) -> list[Part]:
    a, b = inset, 1.0 - inset - size
    return [(u, u + size, v, v + size, 0.0, top, colour) for u in (a, b) for v in (a, b)]


SHAPES: dict[str, tuple[Part, ...]] = {
    "bed": (
        (0.0, 1.0, 0.0, 1.0, 0.0, 0.35, "walnut"),
        (0.05, 1.0, 0.02, 0.98, 0.35, 0.55, "blanket"),
        (0.0, 0.05, 0.0, 1.0, 0.35, 1.0, "walnut"),
        (0.05, 0.25, 0.1, 0.9, 0.55, 0.68, "pillow"),
    ),
    "sofa": (
        (0.0, 1.0, 0.0, 1.0, 0.0, 0.45, "red"),
        (0.0, 1.0, 0.0, 0.25, 0.45, 0.85, "red"),
        (0.0, 0.1, 0.25, 1.0, 0.45, 0.65, "red"),
        (0.9, 1.0, 0.25, 1.0, 0.45, 0.65, "red"),
        (0.1, 0.9, 0.25, 0.95, 0.45, 0.52, "cushion"),
    ),
    "table": ((0.0, 1.0, 0.0, 1.0, 0.7, 0.76, "oak"), *_legs(0.7, "oak")),
    "chair": (
        (0.0, 1.0, 0.0, 1.0, 0.42, 0.47, "pine"),
        *_legs(0.42, "pine", 0.05, 0.12),
        (0.0, 1.0, 0.0, 0.12, 0.47, 0.92, "pine"),
    ),
    "fridge": (
        (0.0, 1.0, 0.0, 1.0, 0.0, 1.9, "white"),
        (0.0, 1.0, 0.97, 1.0, 1.2, 1.23, "steel"),
        (0.82, 0.88, 0.97, 1.0, 0.5, 1.1, "handle"),
        (0.82, 0.88, 0.97, 1.0, 1.35, 1.7, "handle"),
    ),
    "sink": (
        (0.0, 1.0, 0.0, 1.0, 0.0, 0.82, "pine"),
        (0.0, 1.0, 0.0, 1.0, 0.82, 0.88, "steel"),
        (0.45, 0.55, 0.0, 0.2, 0.88, 1.15, "steel"),
        (0.1, 0.9, 0.96, 1.0, 0.35, 0.4, "handle"),
    ),
    "toilet": (
        (0.0, 1.0, 0.0, 0.3, 0.0, 0.8, "porcelain"),
        (0.15, 0.85, 0.3, 1.0, 0.0, 0.4, "porcelain"),
        (0.15, 0.85, 0.3, 1.0, 0.4, 0.44, "steel"),
    ),
    "desk": (
        (0.0, 1.0, 0.0, 1.0, 0.7, 0.75, "walnut"),
        (0.0, 0.3, 0.0, 1.0, 0.0, 0.7, "walnut"),
        (0.92, 1.0, 0.0, 1.0, 0.0, 0.7, "walnut"),
        (0.38, 0.62, 0.1, 0.18, 0.75, 1.1, "black"),
    ),
    "tv": (
        (0.0, 1.0, 0.0, 1.0, 0.0, 0.5, "charcoal"),
        (0.05, 0.95, 0.15, 0.3, 0.55, 1.3, "screen"),
        (0.45, 0.55, 0.15, 0.3, 0.5, 0.55, "black"),
    ),
    "shelf": (
        (0.0, 0.05, 0.0, 1.0, 0.0, 1.8, "oak"),
        (0.95, 1.0, 0.0, 1.0, 0.0, 1.8, "oak"),
        (0.05, 0.95, 0.0, 0.1, 0.0, 1.8, "oak"),
        *((0.05, 0.95, 0.1, 1.0, z, z + 0.04, "oak") for z in (0.0, 0.45, 0.9, 1.35, 1.76)),
        (0.1, 0.45, 0.15, 0.85, 0.04, 0.38, "book red"),
        (0.5, 0.9, 0.15, 0.85, 0.49, 0.8, "book blue"),
        (0.1, 0.6, 0.15, 0.85, 0.94, 1.25, "book green"),
        (0.6, 0.9, 0.15, 0.85, 1.39, 1.68, "book red"),
    ),
    "plant": (
        (0.25, 0.75, 0.25, 0.75, 0.0, 0.35, "terracotta"),
        (0.15, 0.85, 0.0, 1.0, 0.35, 1.1, "leaf"),
        (0.0, 1.0, 0.15, 0.85, 0.45, 1.0, "leaf dark"),
    ),
    "bathtub": (
        (0.0, 1.0, 0.0, 0.1, 0.0, 0.6, "porcelain"),
        (0.0, 1.0, 0.9, 1.0, 0.0, 0.6, "porcelain"),
        (0.0, 0.06, 0.1, 0.9, 0.0, 0.6, "porcelain"),
        (0.94, 1.0, 0.1, 0.9, 0.0, 0.6, "porcelain"),
        (0.06, 0.94, 0.1, 0.9, 0.0, 0.45, "water"),
    ),
    "oven": (
        (0.0, 1.0, 0.0, 1.0, 0.0, 0.9, "charcoal"),
        (0.15, 0.85, 0.97, 1.0, 0.2, 0.6, "glass"),
        (0.0, 1.0, 0.0, 1.0, 0.9, 0.93, "black"),
        (0.1, 0.9, 0.97, 1.0, 0.68, 0.72, "steel"),
    ),
    "armchair": (
        (0.0, 1.0, 0.0, 1.0, 0.0, 0.42, "mustard"),
        (0.0, 1.0, 0.0, 0.25, 0.42, 0.9, "mustard"),
        (0.0, 0.15, 0.25, 1.0, 0.42, 0.62, "mustard"),
        (0.85, 1.0, 0.25, 1.0, 0.42, 0.62, "mustard"),
    ),
    "wardrobe": (
        (0.0, 1.0, 0.0, 1.0, 0.0, 2.0, "oak"),
        (0.49, 0.51, 0.97, 1.0, 0.05, 1.95, "walnut"),
        (0.42, 0.46, 0.97, 1.0, 0.9, 1.2, "handle"),
        (0.54, 0.58, 0.97, 1.0, 0.9, 1.2, "handle"),
    ),
}
"""Each furniture category's parts."""
assert set(SHAPES) == set(FURNITURE)

_NAMES = tuple(COLOURS)
_ROOM_BASE = len(_NAMES)


def colour_table() -> npt.NDArray[np.uint8]:
    """The palette the renderer's colour indices point into: the named colours, then each room
    type's floor and wall (index ``room_colour(type)``, and that plus one)."""
    rows = list(COLOURS.values())
    for kind in ROOM_TYPES:
        rows.extend(ROOM_COLOURS[kind])
    return np.array(rows, dtype=np.uint8)


def colour_index(name: str) -> int:
    """The palette index of a named colour."""
    return _NAMES.index(name)


def room_colour(kind: str) -> int:
    """The palette index of a room type's floor colour (its wall colour is the next one)."""
    return _ROOM_BASE + 2 * ROOM_TYPES.index(kind)


def main_colour(label: str) -> int:
    """The palette index of a furniture category's largest part (the map draws it in that)."""
    parts = SHAPES[label]
    biggest = max(parts, key=lambda p: (p[1] - p[0]) * (p[3] - p[2]) * (p[5] - p[4]))
    return colour_index(biggest[6])


def _back(piece: Box, room: Room | None) -> str:
    """The side of the piece nearer its room's wall ("south", "north", "west" or "east"),
    among the sides along its long axis (all four for a square piece)."""
    if room is None:
        return "south"
    gaps = {
        "south": piece.y0 - room.y0,
        "north": room.y1 - piece.y1,
        "west": piece.x0 - room.x0,
        "east": room.x1 - piece.x1,
    }
    width, depth = piece.x1 - piece.x0, piece.y1 - piece.y0
    if abs(width - depth) > 1e-6:
        keep = ("south", "north") if width > depth else ("west", "east")
        gaps = {k: v for k, v in gaps.items() if k in keep}
    return min(gaps, key=lambda k: gaps[k])


def parts_of(
    piece: Box, rooms: Sequence[Room]
) -> list[tuple[float, float, float, float, float, float, int]]:
    """The piece's parts as world boxes ``x0, y0, x1, y1, z0, z1`` with a palette index."""
    room = next((r for r in rooms if r.contains(*piece.centre)), None)
    back = _back(piece, room)
    out = []
    for u0, u1, v0, v1, z0, z1, colour in SHAPES[piece.label]:
        if back in ("north", "east"):
            v0, v1 = 1.0 - v1, 1.0 - v0
        if back in ("south", "north"):
            (a0, a1), (b0, b1) = (u0, u1), (v0, v1)
        else:
            (a0, a1), (b0, b1) = (v0, v1), (u0, u1)
        w, d = piece.x1 - piece.x0, piece.y1 - piece.y0
        out.append((piece.x0 + a0 * w, piece.y0 + b0 * d, piece.x0 + a1 * w, piece.y0 + b1 * d,
                    z0, z1, colour_index(colour)))  # fmt: skip
    return out
