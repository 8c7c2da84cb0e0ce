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

from dataclasses import dataclass

import numpy as np

_MIN_Z = 1e-3
_TOL = 1e-3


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
    K = _K(K)
    fx, fy, cx, cy, s = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    y = (v - cy) / fy
    x = (u - cx - s * y) / fx
    return np.stack([x, y, np.ones_like(x)], axis=-1).astype(np.float32)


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


def reproject_depth(depth_a: np.ndarray, T_b_a, K, K_b=None, shape_b: tuple[int, int] | None = None) -> Reprojection:
    """Back-project frame a with its depth, move by ``T_b_a``, project into b (``K_b``, default K;
    b's image size ``shape_b``, default a's)."""
    d = np.asarray(depth_a, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"depth_a must be (H, W), got shape {d.shape}")
    T = _T(T_b_a)
    Kb = _K(K if K_b is None else K_b)
    h, w = shape_b if shape_b is not None else d.shape
    # K_b (R K^-1 [u v 1] d + t) in one (HW, 3) x (3, 3) product
    M = (Kb @ T[:3, :3]).astype(np.float32)
    q = pixel_rays(d.shape[0], d.shape[1], K) * d[..., None]
    q = q @ M.T + (Kb @ T[:3, 3]).astype(np.float32)
    z = q[..., 2]
    iz = np.float32(1) / np.maximum(z, np.float32(_MIN_Z))
    u, v = q[..., 0] * iz, q[..., 1] * iz
    tol = np.float32(_TOL)
    valid = (z > _MIN_Z) & (u >= -tol) & (u <= w - 1 + tol) & (v >= -tol) & (v <= h - 1 + tol)
    return Reprojection(u, v, z, valid)


def sample_nearest(image: np.ndarray, u: np.ndarray, v: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """``image`` (H, W[, C]) at the nearest pixel centre of (u, v); 0 outside (or where not ``valid``)."""
    img = np.asarray(image)
    h, w = img.shape[:2]
    ui = np.rint(u)
    vi = np.rint(v)
    inside = (ui >= 0) & (ui <= w - 1) & (vi >= 0) & (vi <= h - 1)
    if valid is not None:
        inside &= valid
    idx = (np.where(inside, vi, 0).astype(np.int64) * w + np.where(inside, ui, 0).astype(np.int64))
    out = np.take(img.reshape(h * w, *img.shape[2:]), idx, axis=0)
    zero = np.zeros((), img.dtype)
    return np.where(inside[..., None] if out.ndim > inside.ndim else inside, out, zero)
