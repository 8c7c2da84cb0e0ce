"""Synthetic RGB-D views for the alignment / dynamic-mask tests, ray-cast with Open3D.

A closed box room with two static boxes and optionally one independently moving box. Intensity is
a procedural function of the 3-D hit point (of the object-local point for the mover, so its texture
moves with it). Rays go through pixel centres at integer coordinates with an asymmetric K, so the
depth returned is exactly z in the OpenCV camera frame (directions have unit z).

Not a test module (no test_ prefix); test files load it by path (pytest's importlib mode does not
put tests/ on sys.path).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from se3_helpers import se3_deg

H, W = 240, 320
# Asymmetric on purpose: fx != fy and an off-centre principal point catch transposed conventions.
K = np.array([[262.0, 0.0, 163.7], [0.0, 251.0, 117.2], [0.0, 0.0, 1.0]])


def texture(P: np.ndarray) -> np.ndarray:
    """Smooth multi-frequency intensity in [0.05, 0.95] from (N, 3) points."""
    x, y, z = P[:, 0], P[:, 1], P[:, 2]
    t = (
        0.5
        + 0.17 * np.sin(5.1 * x + 2.3 * y + 0.7) * np.sin(4.3 * z - 1.9 * y)
        + 0.12 * np.sin(11.7 * x - 8.3 * z + 1.1)
        + 0.09 * np.sin(9.1 * y + 7.3 * z + 0.3)
        + 0.05 * np.sin(23.0 * x + 19.0 * y - 17.0 * z)
    )
    return np.clip(t, 0.05, 0.95)


pose = se3_deg  # pose(rotvec_deg, t) -> 4x4


@dataclass
class View:
    image: np.ndarray  # (H, W, 3) uint8 RGB
    depth: np.ndarray  # (H, W) float32 metres, 0 where no hit
    mover: np.ndarray  # (H, W) bool, pixels that see the moving box


def _box(o3d, lo, hi):
    m = o3d.geometry.TriangleMesh.create_box(*(np.subtract(hi, lo)))
    m.translate(lo)
    return o3d.t.geometry.TriangleMesh.from_legacy(m)


class Scene:
    """Room [-2, 2] x [-1.5, 1.5] x [-1.5, 4.5] (world axes like OpenCV: y down), two static boxes,
    and a mover box of ``mover_size`` whose pose is given per view."""

    def __init__(self, mover_size=(0.7, 0.9, 0.5)):
        import open3d as o3d

        self._o3d = o3d
        self.static = o3d.t.geometry.RaycastingScene()
        self.static.add_triangles(_box(o3d, (-2.0, -1.5, -1.5), (2.0, 1.5, 4.5)))
        self.static.add_triangles(_box(o3d, (-1.1, 0.2, 2.0), (-0.4, 1.5, 2.6)))
        self.static.add_triangles(_box(o3d, (0.6, -0.6, 2.8), (1.3, 0.3, 3.4)))
        # The mover is ray-cast in its own frame (rays are moved, not the mesh).
        self.mover = o3d.t.geometry.RaycastingScene()
        self.mover.add_triangles(_box(o3d, (0, 0, 0), tuple(mover_size)))

    def render(self, T_world_cam: np.ndarray, T_world_mover: np.ndarray | None = None, K_: np.ndarray = K, h=H, w=W) -> View:
        """Ray-cast a view; no ``T_world_mover`` means no mover in the room."""
        o3d = self._o3d
        v, u = np.mgrid[0:h, 0:w].astype(np.float64)
        rays_cam = np.stack([(u - K_[0, 2]) / K_[0, 0], (v - K_[1, 2]) / K_[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
        R, c = T_world_cam[:3, :3], T_world_cam[:3, 3]
        d_world = rays_cam @ R.T  # unit z in the camera: t_hit is the depth
        rays = np.concatenate([np.broadcast_to(c, d_world.shape), d_world], 1).astype(np.float32)
        t = self.static.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)
        mover = np.zeros(len(t), bool)
        if T_world_mover is not None:
            Tm_inv = np.linalg.inv(T_world_mover)
            o_loc = Tm_inv[:3, :3] @ c + Tm_inv[:3, 3]
            d_loc = d_world @ Tm_inv[:3, :3].T
            rays_m = np.concatenate([np.broadcast_to(o_loc, d_loc.shape), d_loc], 1).astype(np.float32)
            t_m = self.mover.cast_rays(o3d.core.Tensor(rays_m))["t_hit"].numpy().astype(np.float64)
            mover = t_m < t
            t = np.where(mover, t_m, t)
        hit = np.isfinite(t)
        t = np.where(hit, t, 0.0)
        P = c + d_world * t[:, None]
        if T_world_mover is not None:
            P_loc = P @ Tm_inv[:3, :3].T + Tm_inv[:3, 3]
            P = np.where(mover[:, None], 1.7 * P_loc + 3.0, P)  # texture rides with the mover
        g = np.where(hit, texture(P), 0.0).reshape(h, w) * 255
        rgb = np.stack([g, g * 0.9 + 10, g * 0.8 + 20], -1).clip(0, 255).astype(np.uint8)
        return View(rgb, t.reshape(h, w).astype(np.float32), mover.reshape(h, w))
