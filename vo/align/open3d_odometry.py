"""Open3D's multi-scale RGB-D odometry (tensor API) as an alternative aligner with the same result.

Frames: Open3D estimates ``source_to_target``, the transform that maps *source* points into the
*target* frame. We pass the current frame as source and the keyframe as target, so its output is
``T_kf_cur`` directly (pinned by tests/vo/test_align_open3d.py with a known synthetic motion).

Information: ``compute_odometry_information_matrix`` returns J^T J of point-to-point residuals for
a left perturbation of ``source_to_target`` (Open3D updates T <- dT · T), tangent order (w, v); it
is converted to GTSAM's right perturbation with the adjoint (``result.information_left_to_gtsam``)
and scaled by 1/sigma^2 of the matched points (Open3D's matrix is in m^-2 without a noise model).

stack.md: the odometry biases unless ``depth_max`` and the depth-difference gate are set for the
data; defaults here suit indoor RGB-D sensors (4 m, 7 cm). ``import open3d`` is slow: done lazily.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from vo.align.pyramid import clean_depth, to_gray
from vo.align.result import AlignResult, failed_result, information_left_to_gtsam, pose_error


@dataclass
class Open3DOdometryConfig:
    method: Literal["hybrid", "intensity", "point_to_plane"] = "hybrid"
    iterations: tuple[int, ...] = (3, 5, 10)  # per level, finest first (Open3D's default, which lists coarsest first)
    depth_max: float = 4.0  # depth units (metres); farther depths are ignored
    depth_outlier_trunc: float = 0.07  # correspondences whose depths differ more are outliers
    depth_huber_delta: float = 0.05
    intensity_huber_delta: float = 0.1
    information_dist: float = 0.07  # correspondence gate of the information matrix
    point_sigma: float = 0.01  # assumed std of a matched point (m), scales the information
    min_fitness: float = 0.2  # fraction of pixels with a correspondence
    max_inlier_rmse: float = 0.05
    max_translation_change: float = 0.5  # from the initial guess, depth units
    max_rotation_change_deg: float = 30.0

    def __post_init__(self):
        if self.method not in ("hybrid", "intensity", "point_to_plane"):
            raise ValueError(f"Open3DOdometryConfig.method: unknown {self.method!r}")
        if not self.iterations:
            raise ValueError("Open3DOdometryConfig.iterations must list at least one level")
        if self.depth_huber_delta > self.depth_outlier_trunc:
            # Open3D would only warn, once per call, and silently fall back to a plain L2 loss
            raise ValueError(
                f"Open3DOdometryConfig: depth_huber_delta ({self.depth_huber_delta}) must not exceed "
                f"depth_outlier_trunc ({self.depth_outlier_trunc})"
            )


def _rgbd(o3d, image: np.ndarray, depth: np.ndarray):
    gray = to_gray(image)
    color = np.ascontiguousarray(np.repeat(gray[..., None], 3, axis=2))  # float32 [0, 1]
    return o3d.t.geometry.RGBDImage(
        o3d.t.geometry.Image(o3d.core.Tensor(color)),
        o3d.t.geometry.Image(o3d.core.Tensor(np.ascontiguousarray(depth[..., None]))),
    )


def open3d_align(
    ref_image: np.ndarray,
    ref_depth: np.ndarray,
    cur_image: np.ndarray,
    cur_depth: np.ndarray,
    K: np.ndarray,
    T_kf_cur_init: np.ndarray,
    cfg: Open3DOdometryConfig | None = None,
) -> AlignResult:
    """Align the current RGB-D frame to the keyframe (ref) with Open3D; depths in depth units, 0 invalid."""
    import open3d as o3d

    cfg = cfg or Open3DOdometryConfig()
    t0 = time.perf_counter()
    T_init = np.asarray(T_kf_cur_init, dtype=np.float64)
    if T_init.shape != (4, 4):
        raise ValueError(f"open3d_align: T_kf_cur_init must be (4, 4), got {T_init.shape}")

    def fail(reason, **kw):
        return failed_result(T_init, reason, "open3d", time_ms=1e3 * (time.perf_counter() - t0), **kw)

    if ref_depth is None or cur_depth is None:
        raise ValueError("open3d_align: Open3D's RGB-D odometry needs depth for both frames")
    if not np.all(np.isfinite(T_init)):
        return fail("not_finite")
    d_ref = clean_depth(ref_depth, cfg.depth_max, "open3d_align: ref_depth")
    d_cur = clean_depth(cur_depth, cfg.depth_max, "open3d_align: cur_depth")
    if d_ref.shape != d_cur.shape:
        raise ValueError(f"open3d_align: depth shapes differ: {d_ref.shape} vs {d_cur.shape}")
    K = np.asarray(K, dtype=np.float64)
    intr = o3d.core.Tensor(K)
    method = {
        "hybrid": o3d.t.pipelines.odometry.Method.Hybrid,
        "intensity": o3d.t.pipelines.odometry.Method.Intensity,
        "point_to_plane": o3d.t.pipelines.odometry.Method.PointToPlane,
    }[cfg.method]
    criteria = [o3d.t.pipelines.odometry.OdometryConvergenceCriteria(int(n)) for n in reversed(cfg.iterations)]
    params = o3d.t.pipelines.odometry.OdometryLossParams(
        cfg.depth_outlier_trunc, cfg.depth_huber_delta, cfg.intensity_huber_delta
    )
    source = _rgbd(o3d, cur_image, d_cur)
    target = _rgbd(o3d, ref_image, d_ref)
    try:
        res = o3d.t.pipelines.odometry.rgbd_odometry_multi_scale(
            source, target, intr, o3d.core.Tensor(T_init), 1.0, cfg.depth_max, criteria, method, params
        )
    except RuntimeError:  # Open3D raises when no pixel has a correspondence at some level
        return fail("too_few_pixels")
    T = res.transformation.numpy().astype(np.float64)
    fitness, rmse = float(res.fitness), float(res.inlier_rmse)
    stats = dict(valid_ratio=fitness, inlier_ratio=fitness, geometric_rms=rmse)
    if not np.all(np.isfinite(T)):
        return fail("not_finite", **stats)
    if fitness < cfg.min_fitness:
        return fail("too_few_pixels", **stats)
    if rmse > cfg.max_inlier_rmse:
        return fail("high_residual", **stats)
    dt, dr = pose_error(T, T_init)
    if dt > cfg.max_translation_change or dr > cfg.max_rotation_change_deg:
        return fail("diverged", **stats)
    info_o3d = o3d.t.pipelines.odometry.compute_odometry_information_matrix(
        source.depth, target.depth, intr, o3d.core.Tensor(T), cfg.information_dist, 1.0, cfg.depth_max
    ).numpy().astype(np.float64)
    information = information_left_to_gtsam(info_o3d, T, order="wv") / cfg.point_sigma**2
    if not np.all(np.isfinite(information)):
        return fail("not_finite", **stats)
    return AlignResult(
        T_kf_cur=T,
        information=information,
        success=True,
        reason="ok",
        method="open3d",
        time_ms=1e3 * (time.perf_counter() - t0),
        num_points=int(round(fitness * d_cur.size)),
        **stats,
    )
