"""Pose-graph edge measurements: conditioned information, fixed-sigma information, depth-unit scale.

- ``condition_information``: the aligner's Gauss-Newton information assumes independent pixels and
  is ~100x overconfident; edges that confident leave loop closures powerless and very large values
  break GTSAM's Sim(3) solve. The covariance is inflated and floored (``EdgeConfig``):
  Sigma' = inflation * Sigma + diag(floor^2), in GTSAM's Pose3 tangent order (rotation, translation).
- ``sigma_information``: a diagonal information from sigmas, for edges with no alignment behind
  them (PoseNet-only odometry, re-anchoring after tracking loss).
- ``relative_depth_scale``: for Sim(3) (monocular) edges, how keyframe j's depth units relate to
  keyframe i's: scale_i_j such that a point of j in j's units times scale_i_j is in i's units
  (``vo.pose_graph`` convention), the median ratio of i's points' depths seen from j (in i's units,
  via T_j_i) to j's own depth there.
"""

from __future__ import annotations

import numpy as np

from vo.config import EdgeConfig
from vo.geometry import reproject_depth, sample_nearest


def sigma_information(trans_sigma: float, rot_sigma_rad: float) -> np.ndarray:
    """6x6 diagonal information, GTSAM order (rotation, translation)."""
    if not (trans_sigma > 0 and rot_sigma_rad > 0):
        raise ValueError(f"sigmas must be > 0, got translation {trans_sigma}, rotation {rot_sigma_rad}")
    return np.diag([1.0 / rot_sigma_rad**2] * 3 + [1.0 / trans_sigma**2] * 3)


def direction_information(T_i_j: np.ndarray, perp_sigma: float, along_sigma: float, rot_sigma_rad: float) -> np.ndarray:
    """6x6 information (GTSAM order, right perturbation: translation error in frame j) of an edge
    whose translation is known in direction (``perp_sigma`` across it) better than in length
    (``along_sigma`` along it): two-view geometry's direction with a length from network depth."""
    if not (perp_sigma > 0 and along_sigma > 0 and rot_sigma_rad > 0):
        raise ValueError(f"sigmas must be > 0, got {perp_sigma}, {along_sigma}, {rot_sigma_rad}")
    T = np.asarray(T_i_j, np.float64)
    d = T[:3, :3].T @ T[:3, 3]
    n = np.linalg.norm(d)
    info = sigma_information(perp_sigma, rot_sigma_rad)
    if n > 1e-12:
        d = d / n
        P = np.outer(d, d)
        info[3:, 3:] = (np.eye(3) - P) / perp_sigma**2 + P / along_sigma**2
    return info


def condition_information(
    information: np.ndarray, median_depth: float, cfg: EdgeConfig, sim3: bool = False
) -> np.ndarray:
    """Inflate and floor the covariance of an alignment (see module docstring); returns a finite
    positive-definite 6x6 information. Directions the alignment did not constrain (eigenvalue ~0)
    end up with a large but finite variance. ``sim3``: the monocular floors (``EdgeConfig.sim3_*``)."""
    info = np.asarray(information, dtype=np.float64)
    if info.shape != (6, 6) or not np.all(np.isfinite(info)):
        raise ValueError(f"information must be a finite (6, 6) matrix, got shape {info.shape}")
    info = 0.5 * (info + info.T)
    lam, V = np.linalg.eigh(info)
    lam = np.maximum(lam, 1e-9)  # unconstrained direction: variance 1e9 before the floor
    cov = (V / lam) @ V.T * float(cfg.information_inflation)
    t_ratio = max(cfg.trans_sigma_floor_ratio, cfg.sim3_trans_sigma_floor_ratio) if sim3 else cfg.trans_sigma_floor_ratio
    r_deg = max(cfg.rot_sigma_floor_deg, cfg.sim3_rot_sigma_floor_deg) if sim3 else cfg.rot_sigma_floor_deg
    t_floor = float(t_ratio) * float(median_depth)
    r_floor = np.radians(float(r_deg))
    cov = cov + np.diag([r_floor**2] * 3 + [t_floor**2] * 3)
    out = np.linalg.inv(cov)
    return 0.5 * (out + out.T)


def relative_depth_scale(
    depth_i: np.ndarray, depth_j: np.ndarray, T_j_i: np.ndarray, K: np.ndarray, min_points: int = 200
) -> tuple[float, int]:
    """(scale_i_j, points used); scale 1.0 with 0 points when too few pixels are comparable.

    ``T_j_i`` maps points of i (in i's units) into j's camera (translation in i's units).
    """
    di = np.asarray(depth_i, dtype=np.float32)
    dj = np.asarray(depth_j, dtype=np.float32)
    if di.shape != dj.shape or di.ndim != 2:
        raise ValueError(f"relative_depth_scale: depths must be (H, W) of one size, got {di.shape} and {dj.shape}")
    di = np.where(np.isfinite(di) & (di > 0), di, np.float32(0))
    dj = np.where(np.isfinite(dj) & (dj > 0), dj, np.float32(0))
    r = reproject_depth(di, T_j_i, K)
    dj_at = sample_nearest(dj, r.u, r.v, r.valid)
    z = r.z
    ok = r.valid & (di > 0) & (dj_at > 0)
    n = int(ok.sum())
    if n < min_points:
        return 1.0, 0
    log_ratio = np.log(z[ok]) - np.log(dj_at[ok])
    return float(np.exp(np.median(log_ratio))), n
