"""Moving-object masks: a synthetic independently moving box is found, occlusions are not flagged,
excluding the mover makes the camera estimate better, real static scenes stay (almost) unmasked."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from vo.align import AlignConfig, align, prepare_reference
from vo.align.result import invert_se3, pose_error
from vo.dynamic_mask import DynamicMaskConfig, dynamic_mask, signed_depth_difference, warp_mask

_spec = importlib.util.spec_from_file_location("vo_align_scenes", Path(__file__).with_name("align_scenes.py"))
scenes = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(scenes)

K = scenes.K
T_KF_CUR = scenes.pose((1.0, -1.5, 0.5), (0.05, -0.02, 0.04))


def _iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


@pytest.fixture(scope="module")
def mover_pair():
    """The box (about a quarter of the image) moves 0.7 m sideways while the camera moves a little."""
    scene = scenes.Scene(mover_size=(0.6, 0.7, 0.4))
    kf = scene.render(np.eye(4), scenes.pose((0, 10, 0), (-0.8, -0.4, 1.3)))
    cur = scene.render(T_KF_CUR, scenes.pose((0, -5, 0), (-0.1, -0.35, 1.25)))
    assert 0.15 < kf.mover.mean() < 0.35 and 0.15 < cur.mover.mean() < 0.35
    return kf, cur


def test_mask_covers_the_mover_in_both_frames(mover_pair):
    kf, cur = mover_pair
    m = dynamic_mask(kf.depth, invert_se3(T_KF_CUR), K, cur.depth)
    assert _iou(m.cur, cur.mover) > 0.5 and _iou(m.kf, kf.mover) > 0.5, (_iou(m.cur, cur.mover), _iou(m.kf, kf.mover))
    # precise too: most flagged pixels are on the mover
    assert (m.cur & cur.mover).sum() > 0.8 * m.cur.sum()
    assert m.cur.shape == cur.depth.shape and m.cur.dtype == bool


def test_occlusion_and_disocclusion_are_not_movers():
    # Static scene, a sideways camera move: boxes occlude and reveal background. D_diff is large
    # there, but negative (the other view sees something nearer), so nothing is flagged.
    scene = scenes.Scene()
    T = scenes.pose((0, 4, 0), (0.25, 0, 0.05))
    a, b = scene.render(np.eye(4)), scene.render(T)
    m = dynamic_mask(a.depth, invert_se3(T), K, b.depth)
    assert m.cur.mean() < 0.003 and m.kf.mean() < 0.003
    s = signed_depth_difference(b.depth, a.depth, T, K)
    occluded = s < -0.05
    assert occluded.mean() > 0.01  # the test can fail: an unsigned |D_diff| mask would flag these


def test_a_mover_that_leaves_only_marks_the_keyframe():
    scene = scenes.Scene(mover_size=(0.6, 0.7, 0.4))
    kf = scene.render(np.eye(4), scenes.pose((0, 0, 0), (-0.3, -0.4, 1.3)))
    cur = scene.render(np.eye(4))  # the mover is gone; the background it hid is now visible
    m = dynamic_mask(kf.depth, np.eye(4), K, cur.depth)
    assert m.cur.mean() < 0.003  # revealed background is static
    assert _iou(m.kf, kf.mover) > 0.7


def test_excluding_the_mover_improves_the_camera_estimate(mover_pair):
    kf, cur = mover_pair
    rng = np.random.default_rng(0)
    init = T_KF_CUR @ scenes.pose(rng.normal(size=3) * 0.6, rng.normal(size=3) * 0.008)  # PoseNet-like guess
    for cfg in (AlignConfig(), AlignConfig(robust_loss="huber")):
        ref = prepare_reference(kf.image, kf.depth, K, cfg)
        plain = align(ref, cur.image, cur.depth, K, init, cfg)
        # masks from the guess (what the VO loop has before aligning), applied on both sides
        m = dynamic_mask(kf.depth, invert_se3(init), K, cur.depth)
        ref_static = prepare_reference(kf.image, kf.depth, K, cfg, exclude_mask=m.kf)
        masked = align(ref_static, cur.image, cur.depth, K, init, cfg, exclude_mask=m.cur)
        e_plain = pose_error(plain.T_kf_cur, T_KF_CUR)[0]
        e_masked = pose_error(masked.T_kf_cur, T_KF_CUR)[0]
        assert masked.success and e_masked < 1e-3, (cfg.robust_loss, e_masked)
        assert e_plain > 5 * e_masked, (cfg.robust_loss, e_plain, e_masked)
        # and the failure without the mask is reported, not silently wrong
        assert not plain.success or e_plain < 0.01, (cfg.robust_loss, plain.summary(), e_plain)


def test_residual_outliers_find_a_mover_without_depth_contrast():
    # A box sliding 3 cm along its own face: its depth stays consistent, its texture does not.
    scene = scenes.Scene(mover_size=(0.6, 0.7, 0.3))
    T = scenes.pose((0.5, -0.8, 0.3), (0.02, -0.01, 0.02))
    kf = scene.render(np.eye(4), scenes.pose((0, 0, 0), (-0.5, -0.4, 1.5)))
    cur = scene.render(T, scenes.pose((0, 0, 0), (-0.47, -0.4, 1.5)))
    r = align(prepare_reference(kf.image, kf.depth, K), cur.image, cur.depth, K, np.eye(4))
    assert r.success
    depth_only = dynamic_mask(kf.depth, invert_se3(r.T_kf_cur), K, cur.depth)
    with_outliers = dynamic_mask(
        kf.depth, invert_se3(r.T_kf_cur), K, cur.depth, outlier_mask_kf=r.outlier_mask, inlier_mask_kf=r.inlier_mask
    )
    assert _iou(depth_only.kf, kf.mover) < 0.2
    assert _iou(with_outliers.kf, kf.mover) > 0.6 and _iou(with_outliers.cur, cur.mover) > 0.6


def test_real_static_scene_has_few_false_positives(shared_data):
    from sequences import open_sequence

    seq = open_sequence(shared_data / "7scenes_redkitchen_0-499", size=(320, 256))
    for i, j in [(40, 45), (240, 250), (320, 321)]:
        fi, fj = seq[i], seq[j]
        ref = prepare_reference(fi.image, fi.depth, fi.K)
        r = align(ref, fj.image, fj.depth, fj.K, np.eye(4))
        assert r.success
        m = dynamic_mask(
            fi.depth, invert_se3(r.T_kf_cur), fi.K, fj.depth, outlier_mask_kf=r.outlier_mask, inlier_mask_kf=r.inlier_mask
        )
        assert m.cur.mean() < 0.04 and m.kf.mean() < 0.04, (i, j, m.cur.mean(), m.kf.mean())
        T_gt = invert_se3(fi.T_world_cam) @ fj.T_world_cam
        assert dynamic_mask(fi.depth, invert_se3(T_gt), fi.K, fj.depth).cur.mean() < 0.01


def test_warp_mask_moves_pixels_with_depth():
    depth = np.full((40, 60), 2.0, np.float32)
    mask = np.zeros((40, 60), bool)
    mask[10:20, 10:20] = True
    T_b_a = np.eye(4)
    T_b_a[0, 3] = 2.0 * 5 / K[0, 0]  # 5 px to the right at 2 m
    out = warp_mask(mask, depth, T_b_a, K)
    assert out[10:20, 15:25].all() and not out[:, :14].any()


def test_errors_name_the_problem():
    d = np.ones((10, 12), np.float32)
    with pytest.raises(ValueError, match="T_cur_kf"):
        dynamic_mask(d, np.full((4, 4), np.nan), K, d)
    with pytest.raises(ValueError, match="shapes differ"):
        dynamic_mask(d, np.eye(4), K, d[:-1])
    with pytest.raises(ValueError, match="inlier_mask_kf"):
        dynamic_mask(d, np.eye(4), K, d, outlier_mask_kf=np.zeros_like(d, bool))
    with pytest.raises(ValueError, match="ddiff_threshold"):
        DynamicMaskConfig(ddiff_threshold=1.5)


def test_signed_differences_are_kept_reduced_and_upsampled_on_demand(mover_pair):
    kf, cur = mover_pair
    m = dynamic_mask(kf.depth, invert_se3(T_KF_CUR), K, cur.depth)
    h, w = kf.depth.shape
    assert m.scale == 2 and m.ddiff_cur_reduced.shape == (h // 2, w // 2)
    up = m.ddiff_cur
    assert up.shape == (h, w) and up.dtype == np.float32
    np.testing.assert_array_equal(up[: h // 2 * 2 : 2, : w // 2 * 2 : 2], m.ddiff_cur_reduced)
    # the mover is nearer than the keyframe saw there: positive signed D_diff on the current mask
    assert np.nanmedian(m.ddiff_cur[m.cur]) > 0.05 and m.ddiff_kf.shape == (h, w)
