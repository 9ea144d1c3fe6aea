"""Images for the wire: RGB arrays to JPEG (Pillow), JPEG bytes untouched."""

from __future__ import annotations

import io
from typing import Any

import numpy as np

from .errors import InvalidInputError

__all__ = ["encode_jpeg"]


def encode_jpeg(image: Any, *, quality: int = 85, max_side_px: int | None = None) -> bytes:
    """JPEG bytes of ``image``.

    Args:
        image: an ``(H, W, 3)`` uint8 RGB array, or JPEG bytes (returned
            untouched, whatever ``quality`` and ``max_side_px`` say).
        quality: JPEG quality, 1..95.
        max_side_px: when given, an array whose longer side exceeds it is
            downscaled (Lanczos, aspect ratio kept) so the longer side is this.

    Raises:
        InvalidInputError: any other image type, shape or dtype, or bad settings.
    """
    if isinstance(image, (bytes, bytearray, memoryview)):
        data = bytes(image)
        if not data.startswith(b"\xff\xd8"):
            raise InvalidInputError(
                f"image: expected JPEG bytes (FF D8 ...), got bytes starting {data[:4]!r}"
            )
        return data
    if (
        not isinstance(image, np.ndarray)
        or image.ndim != 3
        or image.shape[2] != 3
        or image.dtype != np.uint8
    ):
        got = (
            f"shape {image.shape} dtype {image.dtype}"
            if isinstance(image, np.ndarray)
            else type(image).__name__
        )
        raise InvalidInputError(
            f"image: expected an (H, W, 3) uint8 RGB array or JPEG bytes, got {got}"
        )
    if isinstance(quality, bool) or not isinstance(quality, int) or not 1 <= quality <= 95:
        raise InvalidInputError(f"quality: expected an integer in 1..95, got {quality!r}")
    from PIL import Image  # Pillow is imported only when an image is encoded

    picture = Image.fromarray(np.ascontiguousarray(image))
    if max_side_px is not None:
        if isinstance(max_side_px, bool) or not isinstance(max_side_px, int) or max_side_px < 1:
            raise InvalidInputError(
                f"max_side_px: expected a positive integer, got {max_side_px!r}"
            )
        height, width = image.shape[:2]
        longer = max(height, width)
        if longer > max_side_px:
            scale = max_side_px / longer
            size = (max(1, round(width * scale)), max(1, round(height * scale)))
            picture = picture.resize(size, Image.Resampling.LANCZOS)
    buffer = io.BytesIO()
    picture.save(buffer, format="JPEG", quality=quality)
    return buffer.getvalue()
