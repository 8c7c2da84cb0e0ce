"""TSDF fusion of keyframe RGB-D into a sparse voxel-block map (Open3D ``VoxelBlockGrid``, CPU).

Moving-object pixels are removed from the depth (set invalid) before integration, so movers do not
leave ghosts: Open3D only updates blocks near the current surface, so a mover integrated once is
never carved away by later frames that look through where it was.

Conventions: ``T_world_cam`` is camera-to-world (``depth.geometry``); Open3D's ``extrinsic`` is
world-to-camera, so we pass its inverse. Open3D's TSDF kernel projects a voxel to (u, v) with K and
reads pixel (int(u), int(v)): pixel i covers [i, i+1), its centre at i + 0.5. The project's K puts
pixel centres at integer coordinates, so we hand Open3D K with the principal point moved by +0.5
(then int(u + 0.5) is the nearest pixel centre). Pinned by tests/vo/test_fusion.py.

The grid is a hash map of 8³-voxel blocks that grows with the observed *scene*, not with the number
of frames: integrating the same room again reuses its blocks. Open3D is imported lazily.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Literal

import numpy as np


@dataclasses.dataclass
class FusionConfig:
    # "metric": voxel_size / depth_min / depth_max are in depth units (metres for RGB-D).
    # "median_depth": they are multiples of the first integrated frame's median valid depth, for
    # monocular depth in network units (whose metric scale is unknown).
    units: Literal["metric", "median_depth"] = "metric"
    voxel_size: float = 0.02  # indoors; KITTI-scale scenes want ~0.1-0.2
    trunc_voxels: float = 4.0  # TSDF truncation distance in voxels
    depth_min: float = 0.1  # nearer depth is ignored (sensor noise, the camera's own body)
    depth_max: float = 4.0  # farther depth is ignored (noisy, and it grows the map)
    block_resolution: int = 8  # voxels per block edge
    block_count: int = 4000  # initial hash-map capacity in blocks (~10 KB each); grows with the scene
    weight_threshold: float = 0.5  # extraction keeps voxels with weight above this (1 per frame)
    device: str = "CPU:0"


class TsdfFusion:
    """Accumulates RGB-D frames; ``extract_mesh`` / ``extract_point_cloud`` give the map."""

    def __init__(self, cfg: FusionConfig | None = None):
        self.cfg = cfg or FusionConfig()
        c = self.cfg
        for name in ("voxel_size", "trunc_voxels", "depth_max", "block_count", "block_resolution"):
            if not getattr(c, name) > 0:
                raise ValueError(f"FusionConfig.{name} must be > 0, got {getattr(c, name)}")
        if not 0 <= c.depth_min < c.depth_max:
            raise ValueError(f"FusionConfig: need 0 <= depth_min < depth_max, got {c.depth_min}, {c.depth_max}")
        if c.units not in ("metric", "median_depth"):
            raise ValueError(f"FusionConfig.units must be 'metric' or 'median_depth', got {c.units!r}")
        self._grid = None
        self._unit = None  # depth units per config unit, fixed at the first frame
        self.frames_integrated = 0

    # --- resolved sizes -------------------------------------------------------------------------

    @property
    def voxel_size(self) -> float | None:
        """Voxel edge in depth units (None until the first frame fixes it in median_depth mode)."""
        return None if self._unit is None else self.cfg.voxel_size * self._unit

    def _init_grid(self, depth_m: np.ndarray) -> None:
        import open3d as o3d
        import open3d.core as o3c

        c = self.cfg
        if c.units == "metric":
            self._unit = 1.0
        else:
            valid = depth_m[depth_m > 0]
            if valid.size == 0:
                raise ValueError("fusion in median_depth units needs a first frame with valid depth")
            self._unit = float(np.median(valid))
        self._grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"),
            attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
            attr_channels=((1), (1), (3)),
            voxel_size=float(c.voxel_size * self._unit),
            block_resolution=int(c.block_resolution),
            block_count=int(c.block_count),
            device=o3c.Device(c.device),
        )

    # --- integration ----------------------------------------------------------------------------

    def integrate(
        self,
        image: np.ndarray,
        depth_m: np.ndarray,
        K: np.ndarray,
        T_world_cam: np.ndarray,
        exclude_mask: np.ndarray | None = None,
    ) -> None:
        """Fuse one frame. ``image`` (H, W, 3) RGB uint8 (or float in [0, 1]); ``depth_m`` (H, W)
        float, 0 = invalid; ``exclude_mask`` (H, W) bool, True on pixels to leave out (movers)."""
        import open3d as o3d
        import open3d.core as o3c

        depth = np.asarray(depth_m, dtype=np.float32)
        if depth.ndim != 2:
            raise ValueError(f"depth must be (H, W), got shape {depth.shape}")
        h, w = depth.shape
        img = np.asarray(image)
        if img.shape != (h, w, 3):
            raise ValueError(f"image must be (H, W, 3) = ({h}, {w}, 3) to match the depth, got {img.shape}")
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ValueError(f"K must be (3, 3), got {K.shape}")
        T = np.asarray(T_world_cam, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"T_world_cam must be a finite (4, 4) matrix, got shape {T.shape}")
        depth = np.where(np.isfinite(depth), depth, 0).astype(np.float32)
        if exclude_mask is not None:
            mask = np.asarray(exclude_mask, dtype=bool)
            if mask.shape != (h, w):
                raise ValueError(f"exclude_mask must be (H, W) = ({h}, {w}), got {mask.shape}")
            depth = np.where(mask, np.float32(0), depth)
        if self._grid is None:
            self._init_grid(depth)
        depth_min = self.cfg.depth_min * self._unit
        depth_max = self.cfg.depth_max * self._unit
        if depth_min > 0:
            depth = np.where(depth < depth_min, np.float32(0), depth)
        if img.dtype == np.uint8:
            color = img.astype(np.float32) * np.float32(1 / 255)
        else:
            color = np.clip(img.astype(np.float32), 0, 1)

        depth_o3d = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(depth)))
        color_o3d = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(color)))
        intrinsic = o3c.Tensor(_open3d_intrinsic(K))
        extrinsic = o3c.Tensor(_invert_rigid(T))  # Open3D wants world -> camera
        trunc = float(self.cfg.trunc_voxels)
        if not np.any((depth > 0) & (depth <= depth_max)):
            self.frames_integrated += 1
            return  # nothing valid in view (Open3D would raise)
        blocks = self._grid.compute_unique_block_coordinates(depth_o3d, intrinsic, extrinsic, 1.0, depth_max, trunc)
        if blocks.shape[0] == 0:
            self.frames_integrated += 1
            return  # nothing valid in view
        self._grid.integrate(blocks, depth_o3d, color_o3d, intrinsic, extrinsic, 1.0, depth_max, trunc)
        self.frames_integrated += 1

    # --- output ---------------------------------------------------------------------------------

    @property
    def num_blocks(self) -> int:
        return 0 if self._grid is None else int(self._grid.hashmap().size())

    @property
    def capacity_bytes(self) -> int:
        """Memory the block storage holds (capacity x voxels per block x 5 float32 attributes)."""
        if self._grid is None:
            return 0
        return int(self._grid.hashmap().capacity()) * self.cfg.block_resolution**3 * 5 * 4

    def extract_mesh(self):
        """The map as a legacy ``open3d.geometry.TriangleMesh`` with vertex colours in [0, 1]."""
        import open3d as o3d

        if self._grid is None or self.num_blocks == 0:
            return o3d.geometry.TriangleMesh()
        mesh = self._grid.extract_triangle_mesh(weight_threshold=float(self.cfg.weight_threshold)).to_legacy()
        mesh.compute_vertex_normals()
        return mesh

    def extract_point_cloud(self):
        """The map as a legacy ``open3d.geometry.PointCloud`` (surface points, colours, normals)."""
        import open3d as o3d

        if self._grid is None or self.num_blocks == 0:
            return o3d.geometry.PointCloud()
        return self._grid.extract_point_cloud(weight_threshold=float(self.cfg.weight_threshold)).to_legacy()

    def save(self, mesh_path: str | os.PathLike | None, cloud_path: str | os.PathLike | None = None) -> None:
        """Write the mesh and/or point cloud (format from the extension: .ply, .obj, ...)."""
        import open3d as o3d

        if mesh_path is not None:
            mesh_path = Path(mesh_path)
            mesh_path.parent.mkdir(parents=True, exist_ok=True)
            if not o3d.io.write_triangle_mesh(str(mesh_path), self.extract_mesh()):
                raise OSError(f"{mesh_path}: could not write the mesh")
        if cloud_path is not None:
            cloud_path = Path(cloud_path)
            cloud_path.parent.mkdir(parents=True, exist_ok=True)
            if not o3d.io.write_point_cloud(str(cloud_path), self.extract_point_cloud()):
                raise OSError(f"{cloud_path}: could not write the point cloud")


def _open3d_intrinsic(K: np.ndarray) -> np.ndarray:
    """K with pixel centres at integer coordinates -> Open3D's (centres at i + 0.5)."""
    K = K.copy()
    K[0, 2] += 0.5
    K[1, 2] += 0.5
    return K


def _invert_rigid(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    R = T[:3, :3]
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out
