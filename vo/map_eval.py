"""Accuracy / completion of a fused map against a reference surface, and mover contamination.

- accuracy: distance from map samples to the reference (how far the map is from the truth);
- completion: distance from reference samples to the map (how much of the truth the map covers);
- precision / recall / F-score: the fractions of those distances below ``threshold``;
- mover contamination: map points closer to the movers' geometry (the generator's ``movers.ply``:
  mover surfaces sampled at every frame's pose) than to the static scene, and within ``threshold``
  of a mover; and the share of the movers' swept surface that the map covers.

Both surfaces are sampled uniformly (Open3D ``sample_points_uniformly``). Distances to a *mesh*
are exact point-to-triangle distances (Open3D ``RaycastingScene.compute_distance``): nearest-neighbour
distances to samples would carry a bias of about half the sample spacing (~1 cm for 200k points in
a room). Distances to a point cloud are nearest-neighbour distances (scipy ``cKDTree``).
All lengths are in the map's units; the ``*_cm`` fields assume metres.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree


@dataclasses.dataclass
class MapMetrics:
    accuracy_mean_cm: float
    accuracy_median_cm: float
    completion_mean_cm: float
    completion_median_cm: float
    precision: float  # share of map samples within threshold of the reference
    recall: float  # share of reference samples within threshold of the map
    fscore: float
    threshold_cm: float
    n_map_samples: int
    n_reference_samples: int
    mover_fraction: float | None = None  # share of map samples that are mover geometry
    mover_samples: int | None = None
    mover_area_m2: float | None = None  # mover_fraction x map area (meshes only)
    mover_coverage: float | None = None  # share of the movers' swept surface (off the static scene) in the map

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    def summary(self) -> str:
        s = (
            f"accuracy {self.accuracy_mean_cm:.2f} cm mean / {self.accuracy_median_cm:.2f} cm median, "
            f"completion {self.completion_mean_cm:.2f} / {self.completion_median_cm:.2f} cm, "
            f"P/R/F@{self.threshold_cm:g}cm {self.precision:.3f}/{self.recall:.3f}/{self.fscore:.3f}"
        )
        if self.mover_fraction is not None:
            s += f", mover contamination {100 * self.mover_fraction:.2f} % of the map"
            if self.mover_area_m2 is not None:
                s += f" ({self.mover_area_m2:.3f} m²)"
            s += f", mover coverage {100 * self.mover_coverage:.1f} %"
        return s


class _Surface:
    """A mesh or a point set, with uniform samples and a distance query."""

    def __init__(self, geometry, n_samples: int, rng: np.random.Generator, what: str):
        import open3d as o3d

        self.what = what
        self.mesh = None
        self.area = None
        if isinstance(geometry, (str, os.PathLike)):
            geometry = _read_geometry(Path(geometry))
        if isinstance(geometry, o3d.geometry.TriangleMesh) and len(geometry.triangles):
            self.mesh = geometry
            self.area = float(geometry.get_surface_area())
            o3d.utility.random.seed(int(rng.integers(2**31)))
            self.samples = np.asarray(geometry.sample_points_uniformly(int(n_samples)).points)
        else:
            if isinstance(geometry, o3d.geometry.TriangleMesh):
                pts = np.asarray(geometry.vertices)
            elif isinstance(geometry, o3d.geometry.PointCloud):
                pts = np.asarray(geometry.points)
            else:
                pts = np.asarray(geometry, dtype=np.float64)
                if pts.ndim != 2 or (pts.size and pts.shape[1] != 3):
                    raise ValueError(f"{what}: expected a mesh, a point cloud, a path or (N, 3) points, got shape {pts.shape}")
            pts = pts.reshape(-1, 3)
            if len(pts) > n_samples:
                pts = pts[rng.choice(len(pts), int(n_samples), replace=False)]
            self.samples = pts
        self._tree = None
        self._scene = None

    def __len__(self) -> int:
        return len(self.samples)

    def distance(self, query: np.ndarray) -> np.ndarray:
        if not len(query):
            return np.zeros(0)
        if self.mesh is not None:
            import open3d as o3d
            import open3d.core as o3c

            if self._scene is None:
                self._scene = o3d.t.geometry.RaycastingScene()
                self._scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(self.mesh))
            return self._scene.compute_distance(o3c.Tensor(np.ascontiguousarray(query, dtype=np.float32))).numpy().astype(np.float64)
        if not len(self.samples):
            return np.full(len(query), np.inf)
        if self._tree is None:
            self._tree = cKDTree(self.samples)
        return self._tree.query(query, k=1, workers=-1)[0]


def _read_geometry(path: Path):
    import open3d as o3d

    if not path.is_file():
        raise ValueError(f"{path}: file not found")
    mesh = o3d.io.read_triangle_mesh(str(path))
    if len(mesh.triangles):
        return mesh
    cloud = o3d.io.read_point_cloud(str(path))
    if not len(cloud.points) and not len(mesh.vertices):
        raise ValueError(f"{path}: no mesh or points could be read")
    return cloud if len(cloud.points) else mesh


def evaluate_map(
    map_geometry,
    reference,
    *,
    n_samples: int = 200_000,
    threshold: float = 0.05,
    movers=None,
    seed: int = 0,
) -> MapMetrics:
    """Compare a fused map (mesh, point cloud, (N, 3) points or a file) with the reference surface
    (e.g. the generator's ``scene_static.ply``); ``movers``: the movers' geometry (``movers.ply``)."""
    if not threshold > 0:
        raise ValueError(f"threshold must be > 0, got {threshold}")
    rng = np.random.default_rng(seed)
    ref = _Surface(reference, n_samples, rng, "reference")
    if not len(ref):
        raise ValueError("reference: the reference surface is empty")
    recon = _Surface(map_geometry, n_samples, rng, "map")
    acc = ref.distance(recon.samples)  # map -> reference
    comp = recon.distance(ref.samples)  # reference -> map
    precision = float(np.mean(acc < threshold)) if len(acc) else 0.0
    recall = float(np.mean(comp < threshold))
    fscore = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    nan = float("nan")
    metrics = MapMetrics(
        accuracy_mean_cm=100 * float(np.mean(acc)) if len(acc) else nan,
        accuracy_median_cm=100 * float(np.median(acc)) if len(acc) else nan,
        completion_mean_cm=100 * float(np.mean(comp)) if len(acc) else nan,
        completion_median_cm=100 * float(np.median(comp)) if len(acc) else nan,
        precision=precision,
        recall=recall,
        fscore=float(fscore),
        threshold_cm=100 * threshold,
        n_map_samples=len(recon),
        n_reference_samples=len(ref),
    )
    if movers is not None:
        mov = _Surface(movers, 10 * n_samples, rng, "movers")
        if len(mov):
            d_mover = mov.distance(recon.samples)
            on_mover = (d_mover < threshold) & (d_mover < acc)
            metrics.mover_samples = int(on_mover.sum())
            metrics.mover_fraction = float(on_mover.mean()) if len(on_mover) else 0.0
            if recon.area is not None:
                metrics.mover_area_m2 = metrics.mover_fraction * recon.area
            # the movers' swept surface away from the static scene (feet on the floor don't count)
            off_static = ref.distance(mov.samples) >= threshold
            if off_static.any() and len(recon):
                metrics.mover_coverage = float(np.mean(recon.distance(mov.samples[off_static]) < threshold))
            else:
                metrics.mover_coverage = 0.0
        else:
            metrics.mover_samples, metrics.mover_fraction, metrics.mover_coverage = 0, 0.0, 0.0
            metrics.mover_area_m2 = 0.0 if recon.area is not None else None
    return metrics
