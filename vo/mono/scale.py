"""The essential-matrix step's scale from DepthNet depth (DF-VO's scale recovery).

E gives ``T_cur_kf = [R | t]`` with |t| = 1. Triangulating the inliers with it gives depths z_tri in
the keyframe in those unit-baseline units; the keyframe's DepthNet depth d at the same pixels is in
the network's (scale-consistent) units, so the step's length is the robust ratio
s = median(d / z_tri) (in log space), over points seen under at least ``min_triangulation_deg`` (a
small angle makes z_tri unstable). The spread (median absolute deviation of log(d / z_tri)) says
whether the depth and the geometry agree at all; above ``max_log_spread`` there is no scale.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vo.mono.config import ScaleConfig
from vo.mono.motion import backproject, normalise


@dataclass
class ScaleEstimate:
    scale: float  # |t| in keyframe depth units (nan when not valid)
    spread: float  # MAD of log(d / z_tri)
    n_points: int
    valid: bool


def triangulate(pts_kf: np.ndarray, pts_cur: np.ndarray, T_cur_kf: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(depth in the keyframe, triangulation angle in degrees) per match (linear DLT, cv2)."""
    a, b = normalise(pts_kf, K), normalise(pts_cur, K)
    P0 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P1 = np.asarray(T_cur_kf, np.float64)[:3]
    Xh = cv2.triangulatePoints(P0, P1, a.T.astype(np.float64), b.T.astype(np.float64))
    with np.errstate(divide="ignore", invalid="ignore"):
        X = (Xh[:3] / Xh[3]).T
    c1 = -P1[:, :3].T @ P1[:, 3]  # current camera centre in the keyframe
    r0, r1 = X, X - c1
    with np.errstate(divide="ignore", invalid="ignore"):
        cos = np.sum(r0 * r1, 1) / (np.linalg.norm(r0, axis=1) * np.linalg.norm(r1, axis=1))
    ang = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    z_cur = X @ P1[:, :3].T[:, 2] + P1[2, 3]
    z = np.where((X[:, 2] > 0) & (z_cur > 0) & np.isfinite(ang), X[:, 2], np.nan)
    return z, np.where(np.isfinite(z), ang, 0.0)


def scale_from_depth(
    pts_kf: np.ndarray, pts_cur: np.ndarray, depth_kf: np.ndarray, T_cur_kf_unit: np.ndarray, K: np.ndarray, cfg: ScaleConfig
) -> ScaleEstimate:
    """The step length that makes triangulated depth match the keyframe's DepthNet depth."""
    return scale_and_depths(pts_kf, pts_cur, depth_kf, T_cur_kf_unit, K, cfg)[0]


def scale_and_depths(
    pts_kf: np.ndarray, pts_cur: np.ndarray, depth_kf: np.ndarray, T_cur_kf_unit: np.ndarray, K: np.ndarray, cfg: ScaleConfig
) -> tuple[ScaleEstimate, np.ndarray, np.ndarray]:
    """``scale_from_depth`` plus the unit-baseline triangulated depths and which of them voted."""
    z, ang = triangulate(pts_kf, pts_cur, T_cur_kf_unit, K)
    ok = np.isfinite(z) & (z > 0) & (ang >= cfg.min_triangulation_deg) & np.isfinite(depth_kf) & (depth_kf > 0)
    return robust_ratio(depth_kf, z, ok, cfg), z, ok


@dataclass
class SpanFrame:
    """An essential-matrix frame of a keyframe span: the keyframe pixels (as sorted keys) it
    triangulated under enough angle, their unit-baseline depths (log) and its step length."""

    keys: np.ndarray  # int64, sorted, unique
    log_z: np.ndarray
    scale: float  # |t| in keyframe depth units, as tracked

    @classmethod
    def of(cls, pts_kf: np.ndarray, z: np.ndarray, ok: np.ndarray, width: int, scale: float) -> "SpanFrame":
        uv = np.rint(pts_kf[ok]).astype(np.int64)
        keys = uv[:, 1] * int(width) + uv[:, 0]
        keys, first = np.unique(keys, return_index=True)
        return cls(keys, np.log(z[ok][first]), float(scale))


def span_step_factors(final: SpanFrame, earlier: list[SpanFrame], min_points: int) -> list[float | None]:
    """Per earlier frame of a span, the factor that makes its step length consistent with the
    span's last frame (None: too few common points).

    Each frame's length is its own ratio median(d / z_tri) over the points it triangulates under
    enough angle, and which points those are grows with the baseline: the first frames after a
    keyframe see only the near ones. With a network whose depth is flatter than the scene the
    median moves with them (KITTI 07, adapted models: frames in the middle of a span 1.2-1.9x as far
    from the keyframe as the ground truth, after one global scale, the span's last frame 1.0-1.1x,
    directions within 1-3 deg). The same keyframe point triangulated from two frames gives their
    baselines' ratio with no network depth in it (z_tri = Z / |t|), so |t_i| = |t_f| * median(z_f
    / z_i) over their common points, f the last frame — whose length, the keyframe edge, stays."""
    out: list[float | None] = []
    for f in earlier:
        _, ia, ib = np.intersect1d(final.keys, f.keys, assume_unique=True, return_indices=True)
        if len(ia) < min_points or not (f.scale > 0):
            out.append(None)
            continue
        length = final.scale * float(np.exp(np.median(final.log_z[ia] - f.log_z[ib])))
        out.append(length / f.scale)
    return out


def robust_ratio(num: np.ndarray, den: np.ndarray, ok: np.ndarray, cfg: ScaleConfig) -> ScaleEstimate:
    """exp(median(log(num / den))) over ``ok``, its spread (MAD of the log ratios) and whether
    enough points (``min_points``) agree well enough (``max_log_spread``)."""
    n = int(ok.sum())
    if n < cfg.min_points:
        return ScaleEstimate(float("nan"), float("nan"), n, False)
    lr = np.log(num[ok]) - np.log(den[ok])
    med = float(np.median(lr))
    spread = float(np.median(np.abs(lr - med)))
    s = float(np.exp(med))
    return ScaleEstimate(s, spread, n, bool(np.isfinite(s) and spread <= cfg.max_log_spread))


def keyframe_depth_correction(
    pts_kf: np.ndarray,
    pts_cur: np.ndarray,
    depth_kf: np.ndarray,
    T_cur_kf: np.ndarray,
    depth_new: np.ndarray,
    K: np.ndarray,
    cfg: ScaleConfig,
    triangulated: bool,
) -> ScaleEstimate:
    """The factor that brings a new keyframe's DepthNet depth into the current keyframe's units.

    The tracked frame that becomes the next keyframe has inlier matches to the current keyframe and
    a pose ``T_cur_kf`` in its (already corrected) depth units. Their depth in the new frame is
    taken from the geometry (``triangulated``: the two views, as E's scale was; otherwise the
    keyframe depth moved by the pose, for PnP poses) and compared with the new DepthNet depth at
    the same pixels: c = median(z_geometry / d_new) (in log space). That is classical monocular
    VO's scale propagation, measured on matched points (no occlusion bias, unlike a dense warp).
    """
    if triangulated:
        z_kf, ang = triangulate(pts_kf, pts_cur, T_cur_kf, K)
        ok = np.isfinite(z_kf) & (ang >= cfg.min_triangulation_deg)
    else:
        z_kf = np.asarray(depth_kf, np.float64)
        ok = np.isfinite(z_kf) & (z_kf > 0)
    X = backproject(pts_kf, z_kf, K)
    T = np.asarray(T_cur_kf, np.float64)
    z_cur = X @ T[2, :3] + T[2, 3]
    h, w = depth_new.shape
    u = np.rint(pts_cur[:, 0]).astype(np.int64)
    v = np.rint(pts_cur[:, 1]).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    d_new = np.zeros(len(u))
    d_new[inside] = depth_new[v[inside], u[inside]]
    ok &= inside & (d_new > 0) & np.isfinite(z_cur) & (z_cur > 0)
    return robust_ratio(z_cur, d_new, ok, cfg)
