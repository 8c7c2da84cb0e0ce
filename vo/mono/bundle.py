"""Bundle adjustment of the keyframes (GTSAM), at the end of a monocular run.

Why: each keyframe edge's rotation and direction come from two views (the essential matrix of the
frame that became the keyframe), and with the few pixels of parallax of a hand-held indoor camera
those are the trajectory's largest error (``benches/error_budget.py``). A point followed over
several keyframes (``vo.mono.tracks``) sees them under wider baselines.

What is optimised (``BundleConfig``): keyframe poses ``T_world_kf`` (Pose3) and one landmark per
track seen in at least ``min_observations`` keyframes, over

- reprojection errors (``GenericProjectionFactorCal3_S2``, Huber, ``pixel_sigma``);
- the pose graph's result as a prior in what monocular geometry cannot measure: each consecutive
  keyframe edge (``BetweenFactorPose3``) keeps its length tightly (the network's scale; a
  monocular bundle adjustment has none of its own) and its rotation and direction loosely;
- the first keyframe fixed (the gauge).

Three stages. Landmarks start at the anchor keyframe's depth (in world units through the
keyframe's Sim(3) scale) and are first triangulated with the poses held (structure only):
observations then reprojecting worse than ``structure_outlier_px`` (gross mismatches, movers the
masks missed; the poses are not yet right, so the gate is wide) are dropped. Then poses and
landmarks are solved together from there, observations worse than ``outlier_px`` dropped, and
solved once more. (A joint solve straight from the depth-anchored start, with a weak DepthNet's
flat depth, once settled on KITTI 07 with most observations as outliers: 3.0 m instead of 1.1 m.)
The result is applied only when the solve succeeded, explains the inliers no worse than before and
keeps at least ``min_inlier_share`` of them; otherwise the poses come back unchanged, with the reason.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from vo.edges import direction_information
from vo.mono.config import BundleConfig
from vo.mono.tracks import TrackTable


@dataclass
class BundleResult:
    T_world_kf: dict[int, np.ndarray]
    applied: bool
    reason: str  # "ok", "too_few_landmarks", "solver_failed", "no_improvement"
    landmarks: int = 0
    observations: int = 0
    outliers: int = 0
    rms_px_before: float = float("nan")  # over the observations kept, at the pose graph's poses
    rms_px_after: float = float("nan")
    seconds: float = 0.0

    def record(self) -> dict:
        f = lambda x: None if not math.isfinite(x) else round(float(x), 4)  # noqa: E731
        return {
            "applied": self.applied, "reason": self.reason, "landmarks": self.landmarks, "observations": self.observations,
            "outliers": self.outliers, "rms_px_before": f(self.rms_px_before), "rms_px_after": f(self.rms_px_after),
            "seconds": round(self.seconds, 3),
        }


def _reprojection(T_world_kf: np.ndarray, points: np.ndarray, K: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pixel error per observation, depth in the observing camera); ``T_world_kf`` (M, 4, 4) and
    ``points`` (M, 3) per observation."""
    R, t = T_world_kf[:, :3, :3], T_world_kf[:, :3, 3]
    p_cam = np.einsum("mji,mj->mi", R, points - t)  # R^T (X - t)
    z = p_cam[:, 2]
    zs = np.where(np.abs(z) > 1e-12, z, 1e-12)
    proj = np.stack([K[0, 0] * p_cam[:, 0] / zs + K[0, 2], K[1, 1] * p_cam[:, 1] / zs + K[1, 2]], 1)
    return np.linalg.norm(proj - uv, axis=1), z


def _landmarks(table: TrackTable, kf_ids: set, T_world_kf, scale_world_kf, K, cfg: BundleConfig):
    """(track ids, initial world points, observation indices) of the tracks that make landmarks."""
    in_graph = np.isin(table.obs_kf, list(kf_ids))
    counts = np.bincount(table.obs_track[in_graph], minlength=table.num_tracks)
    first = np.full(table.num_tracks, -1, np.int64)
    uniq, idx = np.unique(table.obs_track, return_index=True)
    first[uniq] = idx
    keep = (counts >= cfg.min_observations) & np.isin(table.anchor_kf, list(kf_ids)) & (table.anchor_depth > 0) & (first >= 0)
    tracks = np.flatnonzero(keep)
    if len(tracks) > cfg.max_landmarks:  # a regular subsample keeps the spread over the run
        tracks = tracks[np.linspace(0, len(tracks) - 1, cfg.max_landmarks).astype(np.int64)]
    if len(tracks) == 0:
        return tracks, np.zeros((0, 3)), np.zeros(0, np.int64)
    a = table.anchor_kf[tracks]
    uv = table.obs_uv[first[tracks]]
    s = np.array([1.0 if scale_world_kf is None else float(scale_world_kf[int(k)]) for k in a])
    d = table.anchor_depth[tracks] * s
    rays = np.linalg.solve(K, np.concatenate([uv, np.ones((len(uv), 1))], 1).T).T
    T_a = np.stack([T_world_kf[int(k)] for k in a])
    X = np.einsum("nij,nj->ni", T_a[:, :3, :3], rays * d[:, None]) + T_a[:, :3, 3]
    is_lm = np.zeros(table.num_tracks, bool)
    is_lm[tracks] = True
    obs = np.flatnonzero(in_graph & is_lm[table.obs_track])
    return tracks, X, obs


def bundle_adjust(
    table: TrackTable,
    T_world_kf: Mapping[int, np.ndarray],
    scale_world_kf: Mapping[int, float] | None,
    K: np.ndarray,
    cfg: BundleConfig,
) -> BundleResult:
    """Refined keyframe poses (see the module docstring); ``scale_world_kf``: the keyframes'
    Sim(3) scales (world units per keyframe depth unit), None for 1."""
    import gtsam

    t0 = time.perf_counter()
    K = np.asarray(K, np.float64)
    poses = {int(k): np.asarray(T, np.float64) for k, T in T_world_kf.items()}
    unchanged = lambda reason, **kw: BundleResult(dict(poses), False, reason, seconds=time.perf_counter() - t0, **kw)  # noqa: E731
    ids = sorted(poses)
    if len(ids) < 3:
        return unchanged("too_few_keyframes")
    tracks, X0, obs = _landmarks(table, set(ids), poses, scale_world_kf, K, cfg)
    lm_of_track = np.full(table.num_tracks, -1, np.int64)
    lm_of_track[tracks] = np.arange(len(tracks))
    o_lm, o_kf, o_uv = lm_of_track[table.obs_track[obs]], table.obs_kf[obs], table.obs_uv[obs]
    T_obs = np.stack([poses[int(k)] for k in o_kf]) if len(obs) else np.zeros((0, 4, 4))
    _, z0 = _reprojection(T_obs, X0[o_lm], K, o_uv)
    front = z0 > 0  # an observation behind its camera (wrong initial depth) is left out
    o_lm, o_kf, o_uv = o_lm[front], o_kf[front], o_uv[front]

    def too_few(o_lm, **kw) -> BundleResult | None:
        n = len(np.unique(o_lm))
        return unchanged("too_few_landmarks", landmarks=int(n), observations=int(len(o_lm)), **kw) if n < 20 else None

    if (r := too_few(o_lm)) is not None:
        return r

    cal = gtsam.Cal3_S2(K[0, 0], K[1, 1], 0.0, K[0, 2], K[1, 2])
    px_noise = gtsam.noiseModel.Robust.Create(
        gtsam.noiseModel.mEstimator.Huber.Create(cfg.huber_k), gtsam.noiseModel.Isotropic.Sigma(2, cfg.pixel_sigma)
    )
    xk = lambda k: gtsam.symbol("x", int(k))  # noqa: E731
    lk = lambda i: gtsam.symbol("l", int(i))  # noqa: E731
    lengths = np.array([np.linalg.norm((np.linalg.inv(poses[a]) @ poses[b])[:3, 3]) for a, b in zip(ids[:-1], ids[1:])])
    min_len = cfg.min_length_ratio * max(float(np.median(lengths)), 1e-9)

    def priors() -> gtsam.NonlinearFactorGraph:
        g = gtsam.NonlinearFactorGraph()
        g.add(gtsam.PriorFactorPose3(xk(ids[0]), gtsam.Pose3(poses[ids[0]]), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6 * max(min_len, 1e-3))))
        for a, b, length in zip(ids[:-1], ids[1:], lengths):
            T_ab = np.linalg.inv(poses[a]) @ poses[b]
            L = max(float(length), min_len)
            info = direction_information(T_ab, cfg.direction_sigma_ratio * L, cfg.length_sigma_ratio * L, math.radians(cfg.rotation_sigma_deg))
            g.add(gtsam.BetweenFactorPose3(xk(a), xk(b), gtsam.Pose3(T_ab), gtsam.noiseModel.Gaussian.Information(info)))
        return g

    def solve(o_lm, o_kf, o_uv, start: gtsam.Values, poses_fixed: bool):
        g = gtsam.NonlinearFactorGraph()
        if poses_fixed:  # structure only: each landmark triangulated against the pose graph's poses
            fixed = gtsam.noiseModel.Isotropic.Sigma(6, 1e-6 * max(min_len, 1e-3))
            for k in ids:
                g.add(gtsam.PriorFactorPose3(xk(k), start.atPose3(xk(k)), fixed))
        else:
            g = priors()
        for i, k, uv in zip(o_lm.tolist(), o_kf.tolist(), o_uv):
            g.add(gtsam.GenericProjectionFactorCal3_S2(uv.reshape(2, 1), px_noise, xk(k), lk(i), cal, False, False))
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(cfg.max_iterations)
        params.setRelativeErrorTol(cfg.relative_error_tol)
        return gtsam.LevenbergMarquardtOptimizer(g, start, params).optimize()

    def values_of(v_poses, v_points, o_lm) -> gtsam.Values:
        v = gtsam.Values()
        for k in ids:
            v.insert(xk(k), v_poses(k))
        for i in np.unique(o_lm).tolist():
            v.insert(lk(i), v_points(i))
        return v

    def residuals(v: gtsam.Values, o_lm, o_kf, o_uv):
        T = {k: v.atPose3(xk(k)).matrix() for k in ids}
        P = np.stack([v.atPoint3(lk(i)) for i in o_lm.tolist()])
        err, z = _reprojection(np.stack([T[int(k)] for k in o_kf]), P, K, o_uv)
        return T, err, z

    def inliers(err, z, o_lm, threshold):
        ok = (err <= threshold) & (z > 0)
        return ok & (np.bincount(o_lm[ok], minlength=len(tracks))[o_lm] >= 2)  # a landmark needs two views

    try:
        # 1. structure only (depth-anchored start, poses held): gross mismatches show as outliers
        v1 = solve(o_lm, o_kf, o_uv, values_of(lambda k: gtsam.Pose3(poses[k]), lambda i: gtsam.Point3(*X0[i]), o_lm), True)
        _, err1, z1 = residuals(v1, o_lm, o_kf, o_uv)
        inl = inliers(err1, z1, o_lm, cfg.structure_outlier_px)
        o_lm, o_kf, o_uv, err1 = o_lm[inl], o_kf[inl], o_uv[inl], err1[inl]
        outliers = int((~inl).sum())
        if (r := too_few(o_lm, outliers=outliers)) is not None:
            return r
        # 2. poses and landmarks together, from there; 3. again without what still reprojects badly
        v2 = solve(o_lm, o_kf, o_uv, values_of(lambda k: v1.atPose3(xk(k)), lambda i: v1.atPoint3(lk(i)), o_lm), False)
        _, err2, z2 = residuals(v2, o_lm, o_kf, o_uv)
        inl = inliers(err2, z2, o_lm, cfg.outlier_px)
        outliers += int((~inl).sum())
        o_lm, o_kf, o_uv, err1 = o_lm[inl], o_kf[inl], o_uv[inl], err1[inl]
        if (r := too_few(o_lm, outliers=outliers)) is not None:
            return r
        v3 = solve(o_lm, o_kf, o_uv, values_of(lambda k: v2.atPose3(xk(k)), lambda i: v2.atPoint3(lk(i)), o_lm), False)
        T3, err3, z3 = residuals(v3, o_lm, o_kf, o_uv)
    except RuntimeError as exc:  # an indeterminant system (a keyframe nothing constrains, ...)
        return unchanged(f"solver_failed: {exc}".splitlines()[0][:200])
    # before: the kept observations' error at the pose graph's poses (landmarks triangulated for
    # them, stage 1); after: at the adjusted ones
    before, after = float(np.sqrt(np.mean(err1**2))), float(np.sqrt(np.mean(err3**2)))
    kw = dict(landmarks=int(len(np.unique(o_lm))), observations=int(len(o_lm)), outliers=outliers, rms_px_before=before,
              rms_px_after=after)
    if not (np.isfinite(after) and all(np.all(np.isfinite(T)) for T in T3.values())):
        return unchanged("solver_failed: non-finite result", **kw)
    # the adjustment must explain the observations better and keep them within outlier_px
    ok3 = (err3 <= cfg.outlier_px) & (z3 > 0)
    if after > before or ok3.mean() < cfg.min_inlier_share:
        return unchanged("no_improvement", **kw)
    return BundleResult(T3, True, "ok", seconds=time.perf_counter() - t0, **kw)


def spread_corrections(
    frame_refs: Mapping[int, tuple[int, np.ndarray]],
    frame_index: Mapping[int, int],
    kf_frame_index: Mapping[int, int],
    world_attached: Mapping[int, np.ndarray],
    world_before: Mapping[int, np.ndarray],
    T_world_kf_before: Mapping[int, np.ndarray],
    T_world_kf_after: Mapping[int, np.ndarray],
) -> dict[int, np.ndarray]:
    """Frames between keyframes after the keyframes moved by bundle adjustment.

    A frame tracked against keyframe k, re-attached to k's new pose (``world_attached``), ends its
    span with a jump where keyframe k+1 starts: the adjustment moved k+1 relative to k. Each frame
    is therefore blended (``vo.pose_graph.blend_spans``) between its pose attached to k and its pose
    before the adjustment (``world_before``) carried along with k+1's correction (sequence indices:
    ``frame_index`` per frame, ``kf_frame_index`` per keyframe). Frames of the last keyframe keep
    their attached pose. Returns {frame_id: T_world_frame}."""
    from vo.pose_graph import blend_spans

    nxt = {k: k + 1 for k in kf_frame_index if k + 1 in T_world_kf_after and k + 1 in T_world_kf_before and k + 1 in kf_frame_index}
    correction = {j: T_world_kf_after[j] @ np.linalg.inv(T_world_kf_before[j]) for j in nxt.values()}  # once per keyframe
    carried = {f: correction[nxt[int(k)]] @ np.asarray(world_before[f], np.float64) for f, (k, _) in frame_refs.items() if int(k) in nxt}
    return blend_spans(frame_refs, frame_index, kf_frame_index, nxt, world_attached, carried)
