"""Depth → RGB registration: warp a depth map from the depth camera into the RGB camera.

For every valid depth pixel: back-project with the depth camera's K, move by ``T_rgb_depth`` (maps
depth-camera points into the RGB camera), project with the RGB K and splat to the nearest RGB
pixel; where several depth pixels land on one RGB pixel the *nearest surface wins* (a z-buffer
via ``np.minimum.at``), so a foreground edge never takes the background's depth. RGB pixels that
receive nothing stay 0 (invalid): no hole filling, no depth is invented. When the RGB camera
resolves finer than the depth camera (magnification m = f_rgb / f_depth > 1), each depth pixel is
splatted to a ceil(m) x ceil(m) footprint, so the result has no regular pattern of holes.

The rays K_depth⁻¹·[u, v, 1] (rotated into the RGB frame) are computed once per sequence. With a
pure rotation (zero translation) the RGB pixel a depth pixel lands on does not depend on its
depth, so the target index is precomputed too and a frame costs one scatter.
"""

from __future__ import annotations

import numpy as np


class DepthRegistration:
    def __init__(
        self,
        K_depth: np.ndarray,
        depth_size: tuple[int, int],
        K_rgb: np.ndarray,
        rgb_size: tuple[int, int],
        T_rgb_depth: np.ndarray | None = None,
    ):
        self.K_depth = np.asarray(K_depth, dtype=np.float64)
        self.K_rgb = np.asarray(K_rgb, dtype=np.float64)
        self.depth_size = (int(depth_size[0]), int(depth_size[1]))  # (W, H)
        self.rgb_size = (int(rgb_size[0]), int(rgb_size[1]))
        self.T_rgb_depth = np.eye(4) if T_rgb_depth is None else np.asarray(T_rgb_depth, dtype=np.float64)
        Wd, Hd = self.depth_size
        v, u = np.mgrid[0:Hd, 0:Wd]
        pix = np.stack([u.ravel(), v.ravel(), np.ones(Wd * Hd)]).astype(np.float64)
        rays = np.linalg.solve(self.K_depth, pix)  # (3, N), z = 1
        self._rays_rgb = (self.T_rgb_depth[:3, :3] @ rays).astype(np.float32)  # R·ray
        self._t = self.T_rgb_depth[:3, 3].astype(np.float32)
        magnification = max(self.K_rgb[0, 0] / self.K_depth[0, 0], self.K_rgb[1, 1] / self.K_depth[1, 1])
        self.footprint = int(min(4, max(1, np.ceil(magnification - 1e-6))))
        k = self.footprint
        self._offsets = np.stack(np.meshgrid(np.arange(k), np.arange(k), indexing="xy"), -1).reshape(-1, 2) - (k - 1) / 2
        self._static = bool(np.all(self._t == 0))
        if self._static:
            # no parallax: pixel mapping is a homography, independent of depth
            self._flat_static, self._inside_static = self._project(self._rays_rgb)

    def _project(self, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """RGB-camera points (3, M) -> flat RGB pixel indices (F, M) and inside-and-in-front masks
        (F, M), one row per footprint offset (F = footprint²)."""
        W, H = self.rgb_size
        K = self.K_rgb
        z = P[2]
        front = z > 1e-6
        zs = np.where(front, z, 1.0)
        u = (K[0, 0] * P[0] + K[0, 1] * P[1]) / zs + K[0, 2]
        v = K[1, 1] * P[1] / zs + K[1, 2]
        u = np.rint(u[None] + self._offsets[:, :1])
        v = np.rint(v[None] + self._offsets[:, 1:])
        inside = front[None] & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
        flat = np.where(inside, v * W + u, 0).astype(np.int64)
        return flat, inside

    def __call__(self, depth_m: np.ndarray) -> np.ndarray:
        """Depth (H_d, W_d) float32 metres in the depth camera (0 = invalid) -> (H, W) in the RGB camera."""
        Wd, Hd = self.depth_size
        if depth_m.shape != (Hd, Wd):
            raise ValueError(f"depth map is {depth_m.shape[1]}x{depth_m.shape[0]}, registration was set up for {Wd}x{Hd}")
        z = depth_m.reshape(-1)
        W, H = self.rgb_size
        if self._static:
            keep = self._inside_static & (z > 0)[None]
            flat = self._flat_static[keep]
            z_rgb = np.broadcast_to(z * self._rays_rgb[2], keep.shape)[keep]
        else:
            valid = np.flatnonzero(z > 0)
            P = self._rays_rgb[:, valid] * z[valid] + self._t[:, None]
            flat, inside = self._project(P)
            flat, z_rgb = flat[inside], np.broadcast_to(P[2], inside.shape)[inside]
        out = np.full(W * H, np.inf, dtype=np.float32)
        np.minimum.at(out, flat, z_rgb.astype(np.float32))  # z-buffer: nearest surface wins
        out[np.isinf(out)] = 0.0
        return out.reshape(H, W)

    def describe(self) -> dict:
        return {
            "depth_K": self.K_depth.tolist(),
            "K_rgb": self.K_rgb.tolist(),
            "T_rgb_depth": self.T_rgb_depth.tolist(),
            "depth_size": list(self.depth_size),
            "rgb_size": list(self.rgb_size),
            "method": "forward splat to nearest pixel, z-buffer (nearest surface wins), holes left invalid",
            "footprint": self.footprint,
        }
