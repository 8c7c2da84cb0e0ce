"""Writing predicted depth maps: 16-bit PNG (depth x scale, 0 = invalid) and colourised previews.

Files are written atomically (encode in memory, write a temporary file, os.replace), so a run that
is interrupted never leaves a half-written PNG that a resumed run would take for finished.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

UINT16_MAX = 65535
NICE_SCALES = (5000, 1000, 500, 200, 100, 50, 10, 1)


def default_png_scale(max_depth: float) -> int:
    """The largest of 5000, 1000, 500, ... with max_depth x scale inside uint16 (so no depth the
    network can output saturates): 500 for the default max_depth of 100."""
    for s in NICE_SCALES:
        if max_depth * s <= UINT16_MAX:
            return s
    raise ValueError(f"max_depth {max_depth!r} does not fit a 16-bit PNG at any scale >= 1")


def depth_to_png16(depth: np.ndarray, scale: float) -> np.ndarray:
    """(H, W) depth -> uint16 round(depth x scale); non-finite or <= 0 -> 0 (invalid); saturates."""
    d = np.asarray(depth, dtype=np.float64) * scale
    d = np.where(np.isfinite(d) & (d > 0), d, 0.0)
    return np.clip(np.rint(d), 0, UINT16_MAX).astype(np.uint16)


def colorize_depth(depth: np.ndarray, percentile: float = 95.0) -> np.ndarray:
    """(H, W) depth -> (H, W, 3) uint8 BGR preview of inverse depth (near = bright), normalised per
    frame from its minimum to the given percentile (the Monodepth2 preview convention)."""
    import cv2

    inv = 1.0 / np.maximum(np.asarray(depth, dtype=np.float32), 1e-6)
    lo, hi = float(inv.min()), float(np.percentile(inv, percentile))
    norm = np.clip((inv - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
    return cv2.applyColorMap((norm * 255).astype(np.uint8), cv2.COLORMAP_MAGMA)


def write_image_atomic(path: str | os.PathLike, image: np.ndarray, params: list[int] | None = None) -> None:
    """cv2-encode ``image`` by the file's extension and write it atomically."""
    import cv2

    path = Path(path)
    ok, buf = cv2.imencode(path.suffix, image, params or [])
    if not ok:
        raise OSError(f"{path}: cv2 could not encode a {image.dtype} image of shape {image.shape}")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_bytes(buf.tobytes())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def read_png16_depth(path: str | os.PathLike, scale: float) -> np.ndarray:
    """Read a depth PNG written by ``depth_to_png16``: (H, W) float32, 0 where invalid."""
    import cv2

    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise OSError(f"{path}: cannot read as an image")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise ValueError(f"{path}: expected a single-channel 16-bit PNG, got {raw.dtype} shape {raw.shape}")
    return raw.astype(np.float32) / float(scale)
