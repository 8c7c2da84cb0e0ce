"""Open3D's RGB-D odometry wrapper: frame direction and information-matrix convention pinned."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from vo.align.open3d_odometry import Open3DOdometryConfig, open3d_align
from vo.align.result import information_left_to_gtsam, invert_se3, pose_error

_spec = importlib.util.spec_from_file_location("vo_align_scenes", Path(__file__).with_name("align_scenes.py"))
scenes = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(scenes)

K = scenes.K
T_KF_CUR = scenes.pose((1.5, -2.0, 1.0), (0.04, -0.03, 0.05))


@pytest.fixture(scope="module")
def pair():
    scene = scenes.Scene()
    return scene.render(np.eye(4)), scene.render(T_KF_CUR)


def test_recovers_known_motion_and_direction(pair):
    kf, cur = pair
    r = open3d_align(kf.image, kf.depth, cur.image, cur.depth, K, np.eye(4))
    assert r.success and r.method == "open3d", r.summary()
    dt, dr = pose_error(r.T_kf_cur, T_KF_CUR)
    dt0, dr0 = pose_error(np.eye(4), T_KF_CUR)
    # Open3D looks correspondences up at the *nearest* pixel (roundf in its kernels), so its precision
    # stops near half a pixel: a few millimetres here, where the direct aligner reaches 0.1 mm.
    assert dt < 0.006 and dr < 0.1, (dt, dr)
    assert dt < 0.15 * dt0 and dr < 0.1 * dr0
    # source = current, target = keyframe: the output maps current points into the keyframe
    assert pose_error(r.T_kf_cur, invert_se3(T_KF_CUR))[0] > 0.05


def _matched_points(depth_src, depth_tgt, T_tgt_src, dist):
    """Source points (source frame) and the same points moved into the target frame, for those with
    a target depth within ``dist`` at their rounded projection (Open3D's correspondence rule)."""
    h, w = depth_src.shape
    v, u = np.mgrid[0:h, 0:w]
    z = depth_src.reshape(-1).astype(np.float64)
    ok = z > 0
    X = np.stack([(u.reshape(-1) - K[0, 2]) / K[0, 0] * z, (v.reshape(-1) - K[1, 2]) / K[1, 1] * z, z], 1)[ok]
    P = X @ T_tgt_src[:3, :3].T + T_tgt_src[:3, 3]
    ut = np.rint(K[0, 0] * P[:, 0] / P[:, 2] + K[0, 2]).astype(int)
    vt = np.rint(K[1, 1] * P[:, 1] / P[:, 2] + K[1, 2]).astype(int)
    inside = (ut >= 0) & (ut < w) & (vt >= 0) & (vt < h) & (P[:, 2] > 0)
    X, P, ut, vt = X[inside], P[inside], ut[inside], vt[inside]
    dt = depth_tgt[vt, ut]
    keep = (dt > 0) & (np.abs(dt - P[:, 2]) < dist)
    return X[keep], P[keep]


def _sum_GtG(P):
    """sum_i G(p_i)^T G(p_i), G = [-[p]x | I]: point-to-point J^T J, rotation first."""
    x, y, zz = P[:, 0], P[:, 1], P[:, 2]
    o, one = np.zeros_like(x), np.ones_like(x)
    G = np.stack(
        [np.stack([o, zz, -y, one, o, o], 1), np.stack([-zz, o, x, o, one, o], 1), np.stack([y, -x, o, o, o, one], 1)], 1
    )
    return np.einsum("nki,nkj->ij", G, G)


def test_information_convention():
    """Open3D's information is J^T J of point-to-point residuals at the *target-frame* points with
    rotation first, i.e. a left perturbation of source_to_target in (w, v) order; the wrapper
    converts it with the adjoint. Pinned with a large motion, where source-frame points (a right
    perturbation) give a clearly different matrix."""
    import open3d as o3d

    scene = scenes.Scene()
    T = scenes.pose((8, -10, 5), (0.3, -0.2, 0.25))
    kf, cur = scene.render(np.eye(4)), scene.render(T)

    def o3d_information(T_tgt_src, dist, depth_max):
        return o3d.t.pipelines.odometry.compute_odometry_information_matrix(
            o3d.t.geometry.Image(o3d.core.Tensor(cur.depth[..., None])),
            o3d.t.geometry.Image(o3d.core.Tensor(kf.depth[..., None])),
            o3d.core.Tensor(K),
            o3d.core.Tensor(T_tgt_src),
            dist,
            1.0,
            depth_max,
        ).numpy()

    info = o3d_information(T, 0.07, 6.0)
    X_src, P_tgt = _matched_points(cur.depth, kf.depth, T, 0.07)
    target_frame, source_frame = _sum_GtG(P_tgt), _sum_GtG(X_src)
    norm = np.linalg.norm(target_frame)
    assert np.linalg.norm(info - target_frame) / norm < 0.02
    assert np.linalg.norm(info - source_frame) / norm > 0.1

    # the wrapper reports exactly the adjoint-converted matrix, scaled by 1/sigma^2
    cfg = Open3DOdometryConfig(depth_max=6.0)
    r = open3d_align(kf.image, kf.depth, cur.image, cur.depth, K, T, cfg)
    assert r.success
    expected = information_left_to_gtsam(o3d_information(r.T_kf_cur, cfg.information_dist, cfg.depth_max), r.T_kf_cur, "wv")
    expected /= cfg.point_sigma**2
    np.testing.assert_allclose(r.information, expected, rtol=1e-6, atol=1e-6 * np.abs(expected).max())
    # and that conversion is the source-frame (right-perturbation) sum, reordered: consistent
    conv = information_left_to_gtsam(target_frame, T, "wv")
    np.testing.assert_allclose(conv, source_frame, rtol=1e-6, atol=1e-6 * np.abs(source_frame).max())


def test_failures_return_the_guess(pair):
    kf, cur = pair
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, size=cur.image.shape, dtype=np.uint8)
    dep = rng.uniform(0.5, 3.5, size=cur.depth.shape).astype(np.float32)
    for image, depth, init in [(img, dep, np.eye(4)), (cur.image, cur.depth, scenes.pose((0, 180, 0), (0, 0, 0)))]:
        r = open3d_align(kf.image, kf.depth, image, depth, K, init)
        assert not r.success
        np.testing.assert_array_equal(r.T_kf_cur, init)
        assert np.all(r.information == 0)
    with pytest.raises(ValueError, match="needs depth"):
        open3d_align(kf.image, kf.depth, cur.image, None, K, np.eye(4))
    with pytest.raises(ValueError, match="method"):
        Open3DOdometryConfig(method="icp")
    with pytest.raises(ValueError, match="depth_huber_delta"):
        Open3DOdometryConfig(depth_outlier_trunc=0.04)


def test_real_pair(shared_data):
    from sequences import open_sequence

    seq = open_sequence(shared_data / "7scenes_redkitchen_0-499", size=(320, 256))
    fi, fj = seq[240], seq[245]
    T_gt = invert_se3(fi.T_world_cam) @ fj.T_world_cam
    r = open3d_align(fi.image, fi.depth, fj.image, fj.depth, fi.K, np.eye(4))
    dt, dr = pose_error(r.T_kf_cur, T_gt)
    assert r.success and dt < 0.015 and dr < 0.6, (dt, dr)
    assert dt < 0.5 * pose_error(np.eye(4), T_gt)[0]
