"""Turn a teacher's raw output into the stored "depth-like" map.

Depth-like means: positive, larger = farther, defined up to an unknown scale. Every map is divided
by its median, so stored maps have median 1 (the V3 losses compare pseudo-depth only within an image
— depth ratios for the ranking loss, normals for the normal losses — so the per-image scale carries
no information, and a unit median keeps float16 storage far from its limits).

- ``kind="depth"``: used as is. Non-finite or non-positive values are an error: a depth teacher
  must say something about every pixel.
- ``kind="disparity"`` (DPT, MiDaS, Depth Anything relative models): depth-like = 1 / d where d is
  the disparity divided by its median and clamped below at ``min_disparity`` (1 % of the median),
  so sky / far background (disparity ~ 0 or slightly negative in those models) becomes "far"
  (100 x the median depth) instead of infinite. Affine-invariant disparity has an unknown *shift*
  too; it cannot be removed without metric data, and normals and depth ratios are not invariant to
  it. Export shift-free outputs where the model offers them (LeReS depth with its shift recovery,
  metric Depth Anything, raw DPT disparity rather than min-max normalised PNGs).
"""

from __future__ import annotations

import numpy as np

MIN_DISPARITY = 1e-2  # relative to the median disparity: caps depth-like at 100 x the median


def to_depth_like(raw: np.ndarray, kind: str, where: str = "teacher output") -> np.ndarray:
    """Raw teacher output (H, W) -> float32 depth-like map (H, W), median 1. Errors name ``where``."""
    x = np.asarray(raw, dtype=np.float32)
    x = np.squeeze(x)
    if x.ndim != 2:
        raise ValueError(f"{where}: expected a single-channel (H, W) map, got shape {tuple(np.shape(raw))}")
    finite = np.isfinite(x)
    if not finite.all():
        raise ValueError(f"{where}: {int((~finite).sum())} of {x.size} values are not finite (NaN or inf)")
    if kind == "depth":
        bad = x <= 0
        if bad.any():
            raise ValueError(
                f"{where}: {int(bad.sum())} of {x.size} depth values are <= 0 (expected depth-like > 0, "
                "larger = farther; use kind 'disparity' if larger means nearer)"
            )
        return (x / np.median(x)).astype(np.float32)
    if kind == "disparity":
        positive = x[x > 0]
        if positive.size == 0:
            raise ValueError(f"{where}: no positive disparity values (is this really a disparity map?)")
        d = np.maximum(x / np.median(positive), MIN_DISPARITY)
        depth = 1.0 / d
        return (depth / np.median(depth)).astype(np.float32)
    raise ValueError(f"pseudo-depth kind must be 'depth' or 'disparity', got {kind!r}")
