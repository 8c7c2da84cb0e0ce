"""Numpy camera geometry for the VO loop: back-projection, rigid motion, projection, reprojection
of a depth map into another view and nearest-pixel sampling.

The same conventions as ``depth.geometry`` (its torch versions serve training; the VO loop works on
numpy arrays and needs no autograd, so round trips through torch would only cost time):
- pixel (u, v) = (column, row), integer coordinates are pixel centres;
- camera frame x right, y down, z forward, depth is z; ``T_a_b`` maps points of b into a;
- a reprojected pixel is valid when z > ``min_z`` (1e-3) and it lies within the image up to a 1e-3
  pixel tolerance (float rounding of an exact border pixel); ``sample_nearest`` reads the nearest
  pixel centre (ties to even, as ``grid_sample(mode="nearest", align_corners=True)`` does).
tests/vo/test_geometry.py checks these against ``depth.geometry``.

Arrays are float32 (depths, points, pixels); K and T may be float64 and are applied in float32.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

_MIN_Z = 1e-3
_TOL = 1e-3

# The depth range (depth units: metres for sensor depth) in which a depth is trusted, one default
# for every stage that judges depths (aligner, moving-object mask); monocular runs replace it with
# the checkpoint's range (vo.config.resolve).
MIN_DEPTH = 0.1
MAX_DEPTH = 10.0


def _K(K) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must be (3, 3), got shape {K.shape}")
    return K


def _T(T) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"T must be (4, 4), got shape {T.shape}")
    return T


def pixel_rays(height: int, width: int, K) -> np.ndarray:
    """K^-1 [u, v, 1]^T for every pixel: (H, W, 3) float32 (the point at depth 1)."""
    u, v = _pixel_grid(height, width)
    return backproject_pixels(u, v, np.ones_like(u), K)


def backproject(depth: np.ndarray, K) -> np.ndarray:
    """Depth (H, W) -> camera-frame points (H, W, 3) float32: X = depth * K^-1 [u, v, 1]^T."""
    d = np.asarray(depth, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"depth must be (H, W), got shape {d.shape}")
    return pixel_rays(d.shape[0], d.shape[1], K) * d[..., None]


def backproject_pixels(u: np.ndarray, v: np.ndarray, z: np.ndarray, K) -> np.ndarray:
    """Points (N, 3) float32 of pixels (u, v) at depths z."""
    K = _K(K)
    z = np.asarray(z, dtype=np.float32)
    y = (np.asarray(v, np.float32) - np.float32(K[1, 2])) / np.float32(K[1, 1])
    x = (np.asarray(u, np.float32) - np.float32(K[0, 2]) - np.float32(K[0, 1]) * y) / np.float32(K[0, 0])
    return np.stack([x * z, y * z, z], axis=-1)


def transform_points(T, points: np.ndarray) -> np.ndarray:
    """Apply T (4, 4) to points (..., 3); float32 out."""
    T = _T(T)
    p = np.asarray(points, dtype=np.float32)
    if p.shape[-1] != 3:
        raise ValueError(f"points must be (..., 3), got shape {p.shape}")
    return p @ T[:3, :3].astype(np.float32).T + T[:3, 3].astype(np.float32)


def project(points: np.ndarray, K, min_z: float = _MIN_Z) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera points (..., 3) -> (u, v, z), each (...,) float32. z is clamped to ``min_z`` for the
    division only, so points behind the camera stay finite; mask them with z > min_z."""
    K = _K(K).astype(np.float32)
    p = np.asarray(points, dtype=np.float32)
    z = p[..., 2]
    iz = np.float32(1) / np.maximum(z, np.float32(min_z))
    u = (K[0, 0] * p[..., 0] + K[0, 1] * p[..., 1]) * iz + K[0, 2]
    v = K[1, 1] * p[..., 1] * iz + K[1, 2]
    return u, v, z


@dataclass
class Reprojection:
    """Where frame a's pixels land in frame b (all (H, W))."""

    u: np.ndarray  # float32 pixel coordinates in b
    v: np.ndarray
    z: np.ndarray  # float32 depth of a's points in b's frame
    valid: np.ndarray  # bool: in front of b's camera and inside b's image (a's depth may still be 0)


@functools.lru_cache(maxsize=8)
def _pixel_grid(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) pixel coordinates (H, W) float32, read-only (cached: the VO loop reuses a few sizes)."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    u.setflags(write=False)
    v.setflags(write=False)
    return u, v


def reproject_depth(depth_a: np.ndarray, T_b_a, K, K_b=None, shape_b: tuple[int, int] | None = None) -> Reprojection:
    """Back-project frame a with its depth, move by ``T_b_a``, project into b (``K_b``, default K;
    b's image size ``shape_b``, default a's)."""
    d = np.asarray(depth_a, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"depth_a must be (H, W), got shape {d.shape}")
    T = _T(T_b_a)
    Ka = _K(K)
    Kb = _K(K if K_b is None else K_b)
    h, w = shape_b if shape_b is not None else d.shape
    # K_b (R d K_a^-1 [u v 1] + t) = d (A [u v 1]) + c with A = K_b R K_a^-1: per channel, elementwise
    # (a batched (H, W, 3) x (3, 3) matmul is ~20x slower in numpy)
    A = (Kb @ T[:3, :3] @ np.linalg.inv(Ka)).astype(np.float32)
    c = (Kb @ T[:3, 3]).astype(np.float32)
    u0, v0 = _pixel_grid(*d.shape)
    z = d * (A[2, 0] * u0 + A[2, 1] * v0 + A[2, 2]) + c[2]
    iz = np.float32(1) / np.maximum(z, np.float32(_MIN_Z))
    u = (d * (A[0, 0] * u0 + A[0, 1] * v0 + A[0, 2]) + c[0]) * iz
    v = (d * (A[1, 0] * u0 + A[1, 1] * v0 + A[1, 2]) + c[1]) * iz
    tol = np.float32(_TOL)
    valid = (z > _MIN_Z) & (u >= -tol) & (u <= w - 1 + tol) & (v >= -tol) & (v <= h - 1 + tol)
    return Reprojection(u, v, z, valid)


def sample_nearest(image: np.ndarray, u: np.ndarray, v: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """``image`` (H, W[, C]) at the nearest pixel centre of (u, v); 0 outside (or where not ``valid``)."""
    img = np.asarray(image)
    h, w = img.shape[:2]
    if (
        img.ndim == 2 and img.dtype in (np.float32, np.uint8) and max(h, w) < 32767
        and isinstance(u, np.ndarray) and u.dtype == np.float32 and u.ndim == 2
        and isinstance(v, np.ndarray) and v.dtype == np.float32 and v.shape == u.shape
    ):
        # OpenCV's nearest remap rounds half to even too, and reads 0 outside (NaN included)
        out = cv2.remap(img, u, v, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return out if valid is None else np.where(valid, out, np.zeros((), img.dtype))
    ui = np.rint(u)
    vi = np.rint(v)
    inside = (ui >= 0) & (ui <= w - 1) & (vi >= 0) & (vi <= h - 1)
    if valid is not None:
        inside &= valid
    idx = (np.where(inside, vi, 0).astype(np.int64) * w + np.where(inside, ui, 0).astype(np.int64))
    out = np.take(img.reshape(h * w, *img.shape[2:]), idx, axis=0)
    zero = np.zeros((), img.dtype)
    return np.where(inside[..., None] if out.ndim > inside.ndim else inside, out, zero)
