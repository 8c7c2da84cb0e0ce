"""Image/depth pyramids, gradients and bilinear sampling for the direct aligner (numpy, float32).

Pixel centres are integer coordinates (``depth.geometry``). Each level halves the image with a 2x2
box filter (cv2.INTER_AREA at exactly 0.5), so level l's pixel i covers pixels 2i, 2i+1 of level l-1
and K follows ``scvo_base.intrinsics.scale_intrinsics(K, 0.5, 0.5)`` exactly: u' = (u + 0.5)/2 - 0.5.
(cv2.pyrDown would instead put pixel i at 2i: a different K, a classic half-pixel bug.)
"""

from __future__ import annotations

import cv2
import numpy as np

from scvo_base.intrinsics import scale_intrinsics


def to_gray(image: np.ndarray, where: str = "image") -> np.ndarray:
    """(H, W, 3) RGB or (H, W) gray, uint8 or float in [0, 1] -> (H, W) float32 in [0, 1]."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim == 3 and img.shape[2] == 3:
        if img.dtype == np.uint8:
            return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).astype(np.float32) * np.float32(1 / 255)
        return cv2.cvtColor(img.astype(np.float32, copy=False), cv2.COLOR_RGB2GRAY)
    if img.ndim != 2:
        raise ValueError(f"{where}: expected (H, W, 3) RGB or (H, W) gray, got shape {img.shape}")
    if img.dtype == np.uint8:
        return img.astype(np.float32) * np.float32(1 / 255)
    return img.astype(np.float32, copy=False)


def clean_depth(depth: np.ndarray | None, max_depth: float, where: str = "depth") -> np.ndarray | None:
    """Depth (H, W) -> float32 with 0 where invalid (<= 0, > max_depth, or not finite)."""
    if depth is None:
        return None
    d = np.asarray(depth, dtype=np.float32)
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[..., 0]
    if d.ndim != 2:
        raise ValueError(f"{where}: expected an (H, W) depth map, got shape {d.shape}")
    bad = ~np.isfinite(d) | (d <= 0) | (d > max_depth)
    return np.where(bad, np.float32(0), d)


def _even_crop(x: np.ndarray) -> np.ndarray:
    h, w = x.shape[:2]
    return x[: h - h % 2, : w - w % 2]


def downsample_image(img: np.ndarray) -> np.ndarray:
    img = _even_crop(img)
    return cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_AREA)


_BLOCK = np.ones((2, 2), np.uint8)


def downsample_depth(depth: np.ndarray, max_ratio: float = 1.1) -> np.ndarray:
    """2x2 mean of the valid depths; a block whose valid depths differ by more than ``max_ratio``
    straddles a depth edge and becomes invalid (averaging across it would invent floating points)."""
    d = np.ascontiguousarray(_even_crop(np.asarray(depth, dtype=np.float32)))
    h, w = d.shape[0] // 2, d.shape[1] // 2
    if h == 0 or w == 0:
        return np.zeros((h, w), np.float32)
    # 2x2 block sums (INTER_AREA at exactly 1/2 is the block mean), max and min over the valid
    # depths (a 2x2 max/min filter anchored at the block's first pixel, read at even pixels)
    valid = (d > 0).astype(np.float32)
    total = cv2.resize(d, (w, h), interpolation=cv2.INTER_AREA)
    n = cv2.resize(valid, (w, h), interpolation=cv2.INTER_AREA)
    big = cv2.dilate(d, _BLOCK, anchor=(0, 0), borderType=cv2.BORDER_REPLICATE)[0::2, 0::2]
    inf = np.float32(np.inf)
    small = cv2.erode(np.where(d > 0, d, inf), _BLOCK, anchor=(0, 0), borderType=cv2.BORDER_REPLICATE)[0::2, 0::2]
    ok = (n > 0) & (big <= small * np.float32(max_ratio))
    return np.where(ok, total / np.maximum(n, np.float32(0.25)), np.float32(0))


def image_gradients(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Central differences (d/du, d/dv), one-sided at the border: the slope bilinear sampling sees."""
    gx = np.empty_like(img)
    gy = np.empty_like(img)
    gx[:, 1:-1] = 0.5 * (img[:, 2:] - img[:, :-2])
    gx[:, 0] = img[:, 1] - img[:, 0]
    gx[:, -1] = img[:, -1] - img[:, -2]
    gy[1:-1] = 0.5 * (img[2:] - img[:-2])
    gy[0] = img[1] - img[0]
    gy[-1] = img[-1] - img[-2]
    return gx, gy


_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


def depth_gradients(depth: np.ndarray, max_ratio: float = 1.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Central differences of a depth map with 0 = invalid.

    Returns (dD/du, dD/dv, usable): a pixel is usable when it and its four neighbours are valid and
    their largest and smallest depth differ by at most ``max_ratio`` (a depth edge has no useful slope).
    """
    # min/max over the 4-neighbourhood cross; the zero border makes border pixels unusable
    dmin = cv2.erode(depth, _CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    dmax = cv2.dilate(depth, _CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    usable = (dmin > 0) & (dmax <= dmin * np.float32(max_ratio))
    gx = cv2.Sobel(depth, cv2.CV_32F, 1, 0, ksize=1, scale=0.5)  # kernel [-1, 0, 1] / 2
    gy = cv2.Sobel(depth, cv2.CV_32F, 0, 1, ksize=1, scale=0.5)
    zero = np.float32(0)
    return np.where(usable, gx, zero), np.where(usable, gy, zero), usable


def intrinsics_pyramid(K: np.ndarray, levels: int) -> list[np.ndarray]:
    Ks = [np.asarray(K, dtype=np.float64)]
    for _ in range(levels - 1):
        Ks.append(scale_intrinsics(Ks[-1], 0.5, 0.5))
    return Ks


def image_pyramid(img: np.ndarray, levels: int) -> list[np.ndarray]:
    out = [img]
    for _ in range(levels - 1):
        out.append(downsample_image(out[-1]))
    return out


def depth_pyramid(depth: np.ndarray, levels: int, max_ratio: float = 1.1) -> list[np.ndarray]:
    out = [depth]
    for _ in range(levels - 1):
        out.append(downsample_depth(out[-1], max_ratio))
    return out


def bilinear_gather(stack: np.ndarray, u: np.ndarray, v: np.ndarray):
    """The four neighbours of (u, v) in ``stack`` (H, W, C) and their bilinear weights.

    Returns corners (N, 4, C) in the order (u0,v0), (u0+1,v0), (u0,v0+1), (u0+1,v0+1), weights (N, 4)
    and inside (N,) bool: 0 <= u <= W-1 and 0 <= v <= H-1 (NaN is outside). Points outside read
    pixel (0, 0), so callers must mask with ``inside``. The interpolated value is
    ``(corners * weights[..., None]).sum(1)``.
    """
    h, w, ch = stack.shape
    inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    dt = np.result_type(u.dtype, v.dtype, np.float32)
    u = np.where(inside, u, dt.type(0))
    v = np.where(inside, v, dt.type(0))
    # the top-left neighbour, in floating point (no int/float promotion to float64 on the way)
    u0 = np.minimum(np.floor(u), dt.type(w - 2))
    v0 = np.minimum(np.floor(v), dt.type(h - 2))
    fu = (u - u0).astype(np.float32, copy=False)
    fv = (v - v0).astype(np.float32, copy=False)
    base = v0.astype(np.int32) * w + u0.astype(np.int32)
    idx = base[:, None] + np.array([0, 1, w, w + 1], dtype=np.int32)  # one gather for all four
    corners = np.take(stack.reshape(-1, ch), idx, axis=0)  # ~10x faster than fancy indexing here
    gu = 1 - fu
    gv = 1 - fv
    weights = np.empty((len(fu), 4), np.float32)
    np.multiply(gu, gv, out=weights[:, 0])
    np.multiply(fu, gv, out=weights[:, 1])
    np.multiply(gu, fv, out=weights[:, 2])
    np.multiply(fu, fv, out=weights[:, 3])
    return corners, weights, inside
