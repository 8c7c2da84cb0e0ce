"""sequences.evaluation / sequences.alignment against evo 1.38 (the reference) on the real shared
trajectories, and RPE in seconds against TUM's evaluate_rpe.py algorithm and known drifts.

Agreement with evo is asserted to a *relative* tolerance of 1e-6 (math.isclose rel_tol=1e-6,
abs_tol=1e-12); in practice the numbers agree to ~1e-13.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math

import numpy as np
import pytest
from evo.core import geometry as evo_geometry
from evo.core import metrics as evo_metrics
from evo.core import sync as evo_sync
from evo.tools import file_interface as evo_files
from scipy.spatial.transform import Rotation

from sequences.alignment import sim3_matrix, umeyama_alignment
from sequences.errors import SequenceError
from sequences.evaluation import (
    DEFAULT_MAX_DIFF,
    EvaluationConfig,
    align_trajectory,
    associate,
    evaluate_config,
    evaluate_trajectory,
    read_trajectory_pair,
    rpe,
    rpe_pairs,
)
from sequences.trajectory import Trajectory, read_trajectory, read_tum_trajectory

MAX_DIFF = 0.02

# (estimate, ground truth, KITTI format)
PAIRS = {
    "fr1_rgbdslam": ("freiburg1_xyz-rgbdslam.txt", "freiburg1_xyz-groundtruth.txt", False),
    "fr1_rgbdslam_drift": ("freiburg1_xyz-rgbdslam_drift.txt", "freiburg1_xyz-groundtruth.txt", False),
    "fr1_orb_kf_mono": ("freiburg1_xyz-ORB_kf_mono.txt", "freiburg1_xyz-groundtruth.txt", False),
    "fr2_desk_orb": ("fr2_desk_ORB.txt", "fr2_desk_groundtruth.txt", False),
    "fr2_desk_orb_kf_mono": ("fr2_desk_ORB_kf_mono.txt", "fr2_desk_groundtruth.txt", False),
    "kitti00_orb": ("KITTI_00_ORB.txt", "KITTI_00_gt.txt", True),
}


def close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-12)


def assert_stats_equal(ours, evo_stats: dict, what: str) -> None:
    for key in ("rmse", "mean", "median", "std", "min", "max", "sse"):
        assert close(getattr(ours, key), evo_stats[key]), (what, key, getattr(ours, key), evo_stats[key])


@pytest.fixture(scope="module")
def traj_dir(shared_data):
    return shared_data / "trajectories"


@pytest.fixture(scope="module")
def loaded(traj_dir):
    """Per pair: evo's (ref, est) as read by evo and ours from read_trajectory_pair (read once)."""
    out = {}
    for name, (est_f, gt_f, kitti) in PAIRS.items():
        if kitti:
            evo_ref = evo_files.read_kitti_poses_file(str(traj_dir / gt_f))
            evo_est = evo_files.read_kitti_poses_file(str(traj_dir / est_f))
        else:
            evo_ref = evo_files.read_tum_trajectory_file(str(traj_dir / gt_f))
            evo_est = evo_files.read_tum_trajectory_file(str(traj_dir / est_f))
        est, gt, association, _ = read_trajectory_pair(traj_dir / est_f, traj_dir / gt_f)
        out[name] = (evo_ref, evo_est, est, gt, association, kitti)
    return out


def evo_reference(evo_ref, evo_est, kitti: bool, align: str, deltas=(1, 10)):
    """What evo_ape / evo_rpe compute: associate (TUM), align the estimate, APE translation part,
    RPE translation part and rotation angle (deg) over `delta` frames, consecutive pairs."""
    ref, est = copy.deepcopy(evo_ref), copy.deepcopy(evo_est)
    if not kitti:
        ref, est = evo_sync.associate_trajectories(ref, est, max_diff=MAX_DIFF)
    scale = 1.0
    if align != "none":
        _, _, scale = est.align(ref, correct_scale=(align == "sim3"))
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    out = {"matched": ref.num_poses, "scale": scale, "ape": ape.get_all_statistics(), "rpe": {}}
    for d in deltas:
        rt = evo_metrics.RPE(evo_metrics.PoseRelation.translation_part, d, evo_metrics.Unit.frames)
        rt.process_data((ref, est))
        rr = evo_metrics.RPE(evo_metrics.PoseRelation.rotation_angle_deg, d, evo_metrics.Unit.frames)
        rr.process_data((ref, est))
        out["rpe"][d] = (rt.get_all_statistics(), rr.get_all_statistics(), len(rt.error))
    return out


@pytest.mark.parametrize("align", ["none", "se3", "sim3"])
@pytest.mark.parametrize("pair", list(PAIRS))
def test_metrics_equal_evo(loaded, pair, align):
    evo_ref, evo_est, est, gt, association, kitti = loaded[pair]
    assert association == ("index" if kitti else "time")
    ref = evo_reference(evo_ref, evo_est, kitti, align)
    for delta in (1, 10):
        m = evaluate_trajectory(est, gt, align=align, max_diff=MAX_DIFF, association=association, rpe_delta=delta)
        assert m.matched == ref["matched"]
        assert close(m.scale, ref["scale"]), (m.scale, ref["scale"])
        assert_stats_equal(m.ate, ref["ape"], "ATE")
        rt, rr, n_pairs = ref["rpe"][delta]
        assert len(m.rpe_pairs) == n_pairs
        assert_stats_equal(m.rpe_trans, rt, f"RPE trans delta {delta}")
        assert_stats_equal(m.rpe_rot_deg, rr, f"RPE rot delta {delta}")
        d = m.to_dict()
        assert close(d["ate"]["rmse"], ref["ape"]["rmse"]) and close(d["rpe"]["rot_rmse_deg"], rr["rmse"])
    if align == "none":
        assert m.scale == 1.0
    if align == "sim3" and "mono" in pair:
        assert not close(m.scale, 1.0)  # monocular: the scale is really estimated


def test_kitti_with_times_equals_index_association(traj_dir, loaded):
    """KITTI 00 with its times file: the estimate borrows the gt stamps, same numbers as by index."""
    est, gt, association, timed = read_trajectory_pair(
        traj_dir / "KITTI_00_ORB.txt", traj_dir / "KITTI_00_gt.txt", gt_times=traj_dir / "KITTI_00_gt_times.txt"
    )
    assert association == "index" and timed
    np.testing.assert_array_equal(est.timestamps, gt.timestamps)
    assert gt.timestamps[1] == pytest.approx(0.1037359)
    _, _, est_i, gt_i, _, _ = loaded["kitti00_orb"]
    a = evaluate_trajectory(est, gt, association="index")
    b = evaluate_trajectory(est_i, gt_i, association="index")
    assert a.ate.rmse == b.ate.rmse and a.rpe_trans.rmse == b.rpe_trans.rmse
    # by time, with both given the same stamps: every pose matches itself
    c = evaluate_trajectory(est, gt, association="time")
    assert c.matched == len(est) and c.ate.rmse == pytest.approx(a.ate.rmse, rel=1e-12)


@pytest.mark.parametrize("pair", ["fr1_rgbdslam", "fr2_desk_orb", "fr2_desk_orb_kf_mono"])
@pytest.mark.parametrize("offset", [0.0, 0.013])
def test_association_indices_equal_evo(loaded, pair, offset):
    """Same pose pairs as evo.core.sync (fr2_desk ground truth has a repeated stamp)."""
    evo_ref, evo_est, est, gt, _, _ = loaded[pair]
    # evo_ape tum GT EST: traj_1 = ground truth, traj_2 = estimate, offset_2 applies to the estimate
    ref_s, est_s = evo_sync.associate_trajectories(evo_ref, evo_est, max_diff=MAX_DIFF, offset_2=offset)
    i_est, i_gt = associate(est, gt, MAX_DIFF, offset)
    np.testing.assert_array_equal(est.timestamps[i_est], est_s.timestamps)
    np.testing.assert_array_equal(gt.timestamps[i_gt], ref_s.timestamps)
    np.testing.assert_array_equal(gt.positions[i_gt], ref_s.positions_xyz)
    # evo's lower-level matcher, estimate searched in ground truth (the shorter one is searched)
    idx_short, idx_long = evo_sync.matching_time_indices(evo_est.timestamps, evo_ref.timestamps, MAX_DIFF, -offset)
    np.testing.assert_array_equal(i_est, idx_short)
    np.testing.assert_array_equal(i_gt, idx_long)


def test_association_estimate_longer_than_ground_truth(loaded):
    """Roles swapped (the 3000-pose mocap as 'estimate', RGBD-SLAM as 'ground truth'): evo searches
    the shorter one, now the ground truth; with an offset on the estimate, numbers still equal."""
    evo_ref, evo_est, est, gt, _, _ = loaded["fr1_rgbdslam"]
    offset = 0.007
    ref_s, est_s = evo_sync.associate_trajectories(evo_est, evo_ref, max_diff=MAX_DIFF, offset_2=offset)
    i_est, i_gt = associate(gt, est, MAX_DIFF, offset)  # estimate = the long mocap trajectory
    np.testing.assert_array_equal(gt.timestamps[i_est], est_s.timestamps)
    np.testing.assert_array_equal(est.timestamps[i_gt], ref_s.timestamps)
    est_s.align(ref_s)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref_s, est_s))
    m = evaluate_trajectory(gt, est, align="se3", max_diff=MAX_DIFF, offset=offset)
    assert m.matched == ref_s.num_poses
    assert_stats_equal(m.ate, ape.get_all_statistics(), "ATE swapped")


def test_association_window_is_inclusive_and_nearest():
    gt = _straight_line(np.arange(0.0, 1.0, 0.1))
    est = _straight_line(np.array([0.02, 0.149, 0.151, 0.5, 2.0]))
    i_est, i_gt = associate(est, gt, max_diff=0.02)
    # 0.02 is exactly max_diff from 0.0 (inclusive, as evo); 0.149 and 0.151 are 0.049 from their
    # nearest stamps (rejected); 0.5 is exact; 2.0 is outside the ground truth
    np.testing.assert_array_equal(i_est, [0, 3])
    np.testing.assert_array_equal(i_gt, [0, 5])
    i_est, i_gt = associate(est, gt, max_diff=0.06)
    np.testing.assert_array_equal(i_est, [0, 1, 2, 3])
    np.testing.assert_array_equal(i_gt, [0, 1, 2, 5])  # 0.149 -> 0.1, 0.151 -> 0.2


# ---------------------------------------------------------------------------------------------
# Umeyama


def _random_sim3(rng):
    R = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    return R, rng.normal(size=3) * 3.0, float(rng.uniform(0.2, 5.0))


def test_umeyama_recovers_known_sim3_and_equals_evo():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(3, 50)) * np.array([[3.0], [1.0], [0.2]])  # anisotropic cloud
    R, t, s = _random_sim3(rng)
    dst = s * R @ src + t[:, None]
    R_est, t_est, s_est = umeyama_alignment(src, dst, with_scale=True)
    np.testing.assert_allclose(R_est, R, atol=1e-12)
    np.testing.assert_allclose(t_est, t, atol=1e-12)
    assert s_est == pytest.approx(s, rel=1e-12)
    noisy = dst + rng.normal(size=dst.shape) * 0.05
    for with_scale in (False, True):
        ours = umeyama_alignment(src, noisy, with_scale)
        ref = evo_geometry.umeyama_alignment(src, noisy, with_scale)
        np.testing.assert_allclose(ours[0], ref[0], atol=1e-12)
        np.testing.assert_allclose(ours[1], ref[1], atol=1e-12)
        assert ours[2] == pytest.approx(ref[2], rel=1e-12)
    np.testing.assert_allclose(sim3_matrix(R, t, s) @ np.r_[src[:, 0], 1.0], np.r_[dst[:, 0], 1.0], atol=1e-12)


def test_umeyama_returns_a_rotation_for_mirrored_points():
    rng = np.random.default_rng(2)
    src = rng.normal(size=(3, 30))
    dst = np.diag([1.0, 1.0, -1.0]) @ src  # a reflection: best proper rotation, never det -1
    R, _, _ = umeyama_alignment(src, dst)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_umeyama_degenerate_points_raise():
    line = np.outer(np.array([1.0, 2.0, 3.0]), np.linspace(0, 1, 10))
    with pytest.raises(SequenceError, match="degenerate"):
        umeyama_alignment(line, line + 1.0)
    with pytest.raises(ValueError, match="equal shape"):
        umeyama_alignment(np.zeros((3, 4)), np.zeros((3, 5)))


def test_align_trajectory_recovers_similarity_of_poses():
    rng = np.random.default_rng(3)
    gt = _smooth_trajectory(200, rng)
    R, t, s = _random_sim3(rng)
    # estimate = ground truth seen in another world frame at another scale
    T_est = gt.T_world_cam.copy()
    T_est[:, :3, :3] = R.T @ gt.T_world_cam[:, :3, :3]
    T_est[:, :3, 3] = ((gt.positions - t) @ R) / s
    est = Trajectory(gt.timestamps, T_est)
    aligned, alignment = align_trajectory(est, gt, "sim3")
    assert alignment.scale == pytest.approx(s, rel=1e-10)
    np.testing.assert_allclose(aligned.T_world_cam, gt.T_world_cam, atol=1e-9)
    m = evaluate_trajectory(est, gt, align="sim3")
    assert m.ate.rmse < 1e-9 and m.rpe_trans.rmse < 1e-9 and m.rpe_rot_deg.rmse < 1e-5
    m_se3 = evaluate_trajectory(est, gt, align="se3")
    assert m_se3.scale == 1.0 and m_se3.ate.rmse > 1e-3  # SE(3) cannot undo the scale
    m_none = evaluate_trajectory(est, gt, align="none")
    assert m_none.ate.rmse > m_se3.ate.rmse


# ---------------------------------------------------------------------------------------------
# RPE pairs, seconds unit


def _straight_line(t: np.ndarray) -> Trajectory:
    T = np.tile(np.eye(4), (len(t), 1, 1))
    T[:, 0, 3] = t
    return Trajectory(t, T)


def _smooth_trajectory(n: int, rng, dt: float = 0.1, jitter: float = 0.0) -> Trajectory:
    t = np.arange(n) * dt + rng.uniform(-jitter, jitter, n)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, 3] = np.stack([np.sin(0.3 * t) * 2, np.cos(0.2 * t), 0.1 * t], axis=1)
    T[:, :3, :3] = Rotation.from_rotvec(np.stack([0.2 * np.sin(t), 0.3 * t, 0.1 * np.cos(t)], axis=1)).as_matrix()
    return Trajectory(t, T)


def test_rpe_pairs_in_frames_follow_evo():
    t = np.arange(10, dtype=float)
    np.testing.assert_array_equal(rpe_pairs(t, 3, "frames"), [[0, 3], [3, 6], [6, 9]])
    assert rpe_pairs(t, 3, "frames", all_pairs=True).tolist() == [[i, i + 3] for i in range(7)]
    with pytest.raises(SequenceError, match="delta 10 frames leaves no pose pair: only 10"):
        rpe_pairs(t, 10, "frames")
    with pytest.raises(ValueError, match="whole number"):
        rpe_pairs(t, 1.5, "frames")
    with pytest.raises(ValueError, match="unknown RPE unit"):
        rpe_pairs(t, 1, "metres")


def test_rpe_seconds_translation_drift_is_recovered():
    """Constant velocity plus a known drift of 0.05 m/s: every 1 s pair has 0.05 m RPE."""
    n, dt = 300, 1 / 30
    t = 100.0 + np.arange(n) * dt
    gt = Trajectory(t, np.tile(np.eye(4), (n, 1, 1)))
    gt.T_world_cam[:, :3, 3] = np.stack([0.4 * t, 0.1 * t, np.zeros(n)], axis=1)
    gt.T_world_cam[:, :3, :3] = Rotation.from_euler("z", 0.3 * t[:, None]).as_matrix()
    drift = np.array([0.03, -0.04, 0.0])  # 0.05 m/s
    est = Trajectory(t, gt.T_world_cam.copy())
    est.T_world_cam[:, :3, 3] += (t - t[0])[:, None] * drift
    res = rpe(est, gt, delta=1.0, unit="seconds")
    # every start pose with a partner 1 s later, plus near the end partners within 10 % of 1 s
    dt_pair = t[res.pairs[:, 1]] - t[res.pairs[:, 0]]
    assert np.all(np.abs(dt_pair - 1.0) <= 0.1 + 1e-9)
    assert len(res.pairs) == (n - 30) + 3 and np.count_nonzero(np.isclose(dt_pair, 1.0)) == n - 30
    np.testing.assert_allclose(res.trans_errors, 0.05 * dt_pair, atol=1e-9)
    np.testing.assert_allclose(res.rot_errors_deg, 0.0, atol=1e-6)
    res2 = rpe(est, gt, delta=2.0, unit="seconds", rel_tol=0.01)
    np.testing.assert_allclose(res2.trans_errors, 0.10, atol=1e-9)
    assert len(res2.pairs) == n - 60
    # frames unit over the same span: 30 frames = 1 s
    np.testing.assert_allclose(rpe(est, gt, delta=30, unit="frames").trans_errors, 0.05, atol=1e-9)


def test_rpe_seconds_rotation_drift_is_recovered():
    """Yaw drift of 2 deg/s on a yawing camera: every 0.5 s pair has a 1 deg rotation error."""
    n, dt = 200, 0.05
    t = np.arange(n) * dt
    gt = Trajectory(t, np.tile(np.eye(4), (n, 1, 1)))
    gt.T_world_cam[:, :3, :3] = Rotation.from_euler("z", 0.5 * t[:, None]).as_matrix()
    est = Trajectory(t, gt.T_world_cam.copy())
    est.T_world_cam[:, :3, :3] = gt.T_world_cam[:, :3, :3] @ Rotation.from_euler("z", np.deg2rad(2.0) * t[:, None]).as_matrix()
    res = rpe(est, gt, delta=0.5, unit="seconds", rel_tol=0.01)
    np.testing.assert_allclose(res.rot_errors_deg, 1.0, atol=1e-9)
    assert len(res.pairs) == n - 10
    assert np.all(np.abs(t[res.pairs[:, 1]] - t[res.pairs[:, 0]] - 0.5) < 1e-9)


# TUM RGB-D benchmark's evaluate_rpe.py (fixed delta, unit "s"), transcribed literally.
def _tum_find_closest_index(L, t):
    beginning = 0
    difference = abs(L[0] - t)
    best = 0
    end = len(L)
    while beginning < end:
        middle = int((end + beginning) / 2)
        if abs(L[middle] - t) < difference:
            difference = abs(L[middle] - t)
            best = middle
        if t == L[middle]:
            return middle
        elif L[middle] > t:
            end = middle
        else:
            beginning = middle + 1
    return best


def _tum_ominus(a, b):
    return np.dot(np.linalg.inv(a), b)


def _tum_evaluate_rpe(traj_gt: dict, traj_est: dict, param_delta: float):
    stamps_gt = sorted(traj_gt)
    stamps_est = sorted(traj_est)
    index_est = sorted(traj_est)
    pairs = []
    for i in range(len(traj_est)):
        j = _tum_find_closest_index(index_est, index_est[i] + param_delta)
        if j != len(traj_est) - 1:
            pairs.append((i, j))
    gt_interval = np.median([s - t for s, t in zip(stamps_gt[1:], stamps_gt[:-1])])
    gt_max_time_difference = 2 * gt_interval
    result = []
    for i, j in pairs:
        stamp_est_0 = stamps_est[i]
        stamp_est_1 = stamps_est[j]
        stamp_gt_0 = stamps_gt[_tum_find_closest_index(stamps_gt, stamp_est_0)]
        stamp_gt_1 = stamps_gt[_tum_find_closest_index(stamps_gt, stamp_est_1)]
        if abs(stamp_gt_0 - stamp_est_0) > gt_max_time_difference or abs(stamp_gt_1 - stamp_est_1) > gt_max_time_difference:
            continue
        error44 = _tum_ominus(_tum_ominus(traj_est[stamp_est_1], traj_est[stamp_est_0]), _tum_ominus(traj_gt[stamp_gt_1], traj_gt[stamp_gt_0]))
        trans = np.linalg.norm(error44[0:3, 3])
        rot = np.arccos(min(1, max(-1, (np.trace(error44[0:3, 0:3]) - 1) / 2)))
        result.append((i, j, trans, rot))
    return result


@pytest.mark.parametrize("rotation_noise", [False, True])
def test_rpe_seconds_equals_tum_evaluate_rpe(rotation_noise):
    """Pairs and errors equal TUM's algorithm on jittered 10 Hz stamps. Differences by design: TUM
    drops a pair ending on the last pose (its clamp sentinel); ours keeps it. TUM composes the error
    as P_rel Q_rel^-1, evo (and we) as Q_rel^-1 P_rel: same rotation angle, and the same translation
    norm when the estimate's rotations are exact, so translations are compared in that case."""
    rng = np.random.default_rng(4)
    gt = _smooth_trajectory(300, rng, dt=0.1, jitter=0.02)
    est = Trajectory(gt.timestamps, gt.T_world_cam.copy())
    est.T_world_cam[:, :3, 3] += rng.normal(size=(300, 3)) * 0.01 + np.linspace(0, 1, 300)[:, None] * [0.2, 0, 0.1]
    if rotation_noise:
        est.T_world_cam[:, :3, :3] = est.T_world_cam[:, :3, :3] @ Rotation.from_rotvec(rng.normal(size=(300, 3)) * 0.01).as_matrix()
    tum = _tum_evaluate_rpe(dict(zip(gt.timestamps, gt.T_world_cam)), dict(zip(est.timestamps, est.T_world_cam)), 1.0)
    ours = rpe(est, gt, delta=1.0, unit="seconds")
    tum_pairs = [(i, j) for i, j, _, _ in tum]
    our_pairs = [tuple(p) for p in ours.pairs.tolist()]
    assert len(tum_pairs) > 250
    extra = set(our_pairs) - set(tum_pairs)
    assert set(tum_pairs) <= set(our_pairs) and all(j == 299 for _, j in extra) and len(extra) <= 1
    k = np.array([our_pairs.index(p) for p in tum_pairs])
    # 1e-5 deg: TUM's arccos of the trace loses ~1e-6 deg near zero angles
    np.testing.assert_allclose(ours.rot_errors_deg[k], np.rad2deg([r for *_, r in tum]), atol=1e-5)
    if not rotation_noise:
        np.testing.assert_allclose(ours.trans_errors[k], [tr for _, _, tr, _ in tum], rtol=1e-9)


def test_rpe_seconds_skips_pairs_across_a_time_gap():
    t = np.r_[np.arange(0, 3, 0.1), np.arange(6, 9, 0.1)]  # a 3 s gap
    pairs = rpe_pairs(t, 1.0, "seconds", rel_tol=0.05)
    dt = t[pairs[:, 1]] - t[pairs[:, 0]]
    np.testing.assert_allclose(dt, 1.0, atol=1e-9)
    assert len(pairs) == 2 * 20  # none across the gap
    chain = rpe_pairs(t, 1.0, "seconds", all_pairs=False, rel_tol=0.05)
    assert np.all(chain[1:, 0] >= chain[:-1, 1])  # non-overlapping
    np.testing.assert_allclose(t[chain[:, 1]] - t[chain[:, 0]], 1.0, atol=1e-9)
    with pytest.raises(SequenceError, match="leaves no pose pair"):
        rpe_pairs(t, 20.0, "seconds")


# ---------------------------------------------------------------------------------------------
# errors a user can make


def test_no_overlap_names_both_time_ranges():
    gt = _straight_line(np.arange(0.0, 10.0, 0.1))
    est = _straight_line(np.arange(100.0, 110.0, 0.1))
    with pytest.raises(SequenceError, match=r"no poses match within max_diff 0.02 s: est.txt covers 100\.0+\.\.109\.9.* gt.txt covers 0\.0+\.\.9\.9"):
        evaluate_trajectory(est, gt, est_name="est.txt", gt_name="gt.txt")


def test_too_few_matches_to_align():
    gt = _straight_line(np.arange(0.0, 10.0, 0.1))
    est = _straight_line(np.array([0.0, 5.0]))
    with pytest.raises(SequenceError, match="only 2 matched poses: se3 alignment needs at least 3"):
        evaluate_trajectory(est, gt, align="se3")
    m = evaluate_trajectory(est, gt, align="none")
    assert m.matched == 2 and m.ate.max == 0.0
    with pytest.raises(SequenceError, match="degenerate"):  # 5 collinear positions
        evaluate_trajectory(_straight_line(np.arange(5.0)), _straight_line(np.arange(5.0)), align="sim3")


def test_bad_settings_raise_value_errors():
    gt = _smooth_trajectory(50, np.random.default_rng(5))
    with pytest.raises(ValueError, match="unknown alignment 'affine': expected one of none, se3, sim3"):
        evaluate_trajectory(gt, gt, align="affine")
    with pytest.raises(SequenceError, match="delta 50 frames leaves no pose pair: only 50 matched poses"):
        evaluate_trajectory(gt, gt, rpe_delta=50)
    with pytest.raises(ValueError, match="RPE delta must be positive"):
        evaluate_trajectory(gt, gt, rpe_delta=0)
    with pytest.raises(ValueError, match="max_diff"):
        evaluate_trajectory(gt, gt, max_diff=-1.0)
    with pytest.raises(SequenceError, match="cannot associate by index: estimate has 49 poses, ground truth has 50"):
        evaluate_trajectory(gt[1:], gt, association="index")


def test_read_trajectory_pair_kitti_rules(traj_dir, tmp_path):
    short = tmp_path / "short_kitti.txt"
    short.write_text("".join((traj_dir / "KITTI_00_ORB.txt").read_text().splitlines(keepends=True)[:100]))
    with pytest.raises(SequenceError, match=r"short_kitti.txt: no timestamps \(KITTI format\).*100 estimated vs 4541.*--est-times"):
        read_trajectory_pair(short, traj_dir / "KITTI_00_gt.txt")
    # mixing TUM and KITTI of different length needs times too
    with pytest.raises(SequenceError, match="--gt-times"):
        read_trajectory_pair(traj_dir / "freiburg1_xyz-rgbdslam.txt", traj_dir / "KITTI_00_gt.txt")
    with pytest.raises(SequenceError, match="file not found"):
        read_trajectory_pair(tmp_path / "missing.txt", traj_dir / "KITTI_00_gt.txt")


def test_repeated_ground_truth_stamps_are_kept_only_when_allowed(traj_dir):
    path = traj_dir / "fr2_desk_groundtruth.txt"
    with pytest.raises(SequenceError, match=r"fr2_desk_groundtruth.txt:10863: timestamp 1311868229.576000 is not after"):
        read_tum_trajectory(path)
    gt = read_trajectory(path, allow_duplicate_stamps=True)
    assert len(gt) == 20957 and np.count_nonzero(np.diff(gt.timestamps) == 0) == 1
    # decreasing stamps cannot be associated
    t = Trajectory(np.array([0.0, 1.0, 0.5]), np.tile(np.eye(4), (3, 1, 1)))
    with pytest.raises(SequenceError, match="sorted"):
        associate(t, t)


def test_to_dict_schema_and_config(loaded):
    _, _, est, gt, association, _ = loaded["fr1_orb_kf_mono"]
    cfg = EvaluationConfig(align="sim3", rpe_delta=10)
    m = evaluate_config(est, gt, cfg)
    d = json.loads(json.dumps(m.to_dict()))
    assert set(d["ate"]) >= {"rmse", "mean", "median", "max", "std"}
    assert set(d["rpe"]) >= {"trans_rmse", "rot_rmse_deg", "trans_mean", "rot_mean_deg", "pairs"}
    assert d["matched"] == m.matched == len(m.ate_errors) == len(m.timestamps)
    assert d["align"] == "sim3" and d["scale"] == m.scale and d["max_diff"] == DEFAULT_MAX_DIFF
    assert d["rpe_delta"] == 10 and d["rpe_unit"] == "frames" and d["rpe"]["pairs"] == len(m.rpe_pairs)
    np.testing.assert_allclose(np.array(d["alignment_sim3"])[:3, :3], m.scale * m.alignment.R)
    same = evaluate_trajectory(est, gt, **dataclasses.asdict(cfg))
    assert same.ate.rmse == m.ate.rmse
    assert "max_diff 0.02 s" in m.format_table() and "Sim(3)" in m.format_table()
