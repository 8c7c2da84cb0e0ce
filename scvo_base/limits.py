"""Bounds on what a user may ask for, in one place (pure Python: the CLI checks options with it
before anything heavy is imported).

Image size: 8K video is 33 Mpx; a request far beyond it is a typo (100000x100000 would need 30 GB per
RGB frame) that would otherwise end in an out-of-memory traceback after minutes, or in empty folders.
"""

from __future__ import annotations

MAX_IMAGE_SIDE = 16384  # pixels, either side
MAX_IMAGE_PIXELS = 64_000_000  # W x H


def check_image_size(width: int, height: int, where: str = "size", minimum: int = 1) -> tuple[int, int]:
    """(W, H) as ints when ``minimum`` <= each side <= MAX_IMAGE_SIDE and W x H <= MAX_IMAGE_PIXELS;
    else a ValueError naming ``where`` and the bounds."""
    w, h = int(width), int(height)
    if w < minimum or h < minimum:
        raise ValueError(f"{where}: width and height must be at least {minimum} pixels, got {w}x{h}")
    if w > MAX_IMAGE_SIDE or h > MAX_IMAGE_SIDE or w * h > MAX_IMAGE_PIXELS:
        raise ValueError(
            f"{where}: {w}x{h} is too large (at most {MAX_IMAGE_SIDE} pixels a side and "
            f"{MAX_IMAGE_PIXELS // 1_000_000} megapixels)"
        )
    return w, h
