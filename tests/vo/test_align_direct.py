"""Direct RGB-D alignment: known motions recovered (synthetic and real), Jacobians, information
matrix in GTSAM's convention, robustness (never a NaN pose), masks and input errors."""

import dataclasses
import importlib.util
from pathlib import Path

import gtsam
import numpy as np
import pytest

from vo.align import direct
from vo.align.result import invert_se3, pose_error

_spec = importlib.util.spec_from_file_location("vo_align_scenes", Path(__file__).with_name("align_scenes.py"))
scenes = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(scenes)

K = scenes.K
T_KF_CUR = scenes.pose((1.5, -2.0, 1.0), (0.04, -0.03, 0.05))  # 4-7 cm, ~2.7 deg


@pytest.fixture(scope="module")
def pair():
    scene = scenes.Scene()
    return scene.render(np.eye(4)), scene.render(T_KF_CUR)


@pytest.fixture(scope="module")
def reference(pair):
    kf, _ = pair
    return direct.prepare_reference(kf.image, kf.depth, K, direct.AlignConfig())


def _noisy(T, seed, trans=0.015, rot_deg=1.0):
    """A PoseNet-like guess: the truth disturbed by ~trans metres and ~rot_deg degrees."""
    rng = np.random.default_rng(seed)
    dt = rng.normal(size=3)
    dr = rng.normal(size=3)
    noise = scenes.pose(rot_deg * dr / np.linalg.norm(dr), trans * dt / np.linalg.norm(dt))
    return T @ noise


# --- known motion, synthetic ----------------------------------------------------------------------


def test_recovers_known_motion_from_identity(pair, reference):
    _, cur = pair
    r = direct.align(reference, cur.image, cur.depth, K, np.eye(4))
    assert r.success, r.summary()
    dt, dr = pose_error(r.T_kf_cur, T_KF_CUR)
    assert dt < 1e-3 and dr < 0.05, (dt, dr)
    # direction pinned: T_kf_cur maps current points into the keyframe, the inverse is far off
    assert pose_error(r.T_kf_cur, invert_se3(T_KF_CUR))[0] > 0.05
    assert r.inlier_ratio > 0.9 and r.valid_ratio > 0.8 and r.photometric_rms < 0.01
    assert np.all(np.isfinite(r.information)) and np.linalg.eigvalsh(r.information).min() > 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_recovers_known_motion_from_noisy_init(pair, reference, seed):
    _, cur = pair
    init = _noisy(T_KF_CUR, seed)
    assert pose_error(init, T_KF_CUR)[0] > 0.01
    r = direct.align(reference, cur.image, cur.depth, K, init)
    dt, dr = pose_error(r.T_kf_cur, T_KF_CUR)
    assert r.success and dt < 1e-3 and dr < 0.05, (dt, dr, r.summary())


@pytest.mark.parametrize("term", ["photometric", "geometric"])
def test_each_residual_alone_recovers_the_motion(pair, term):
    kf, cur = pair
    cfg = direct.AlignConfig(use_photometric=term == "photometric", use_geometric=term == "geometric")
    ref = direct.prepare_reference(kf.image, kf.depth, K, cfg)
    r = direct.align(ref, cur.image, cur.depth if term == "geometric" else None, K, np.eye(4), cfg)
    dt, dr = pose_error(r.T_kf_cur, T_KF_CUR)
    assert r.success and dt < 1e-3 and dr < 0.05, (term, dt, dr)


def test_affine_brightness_change_is_estimated(pair, reference):
    _, cur = pair
    darker = np.clip(0.8 * cur.image.astype(np.float32) + 15.0, 0, 255).astype(np.uint8)  # a=0.8, b=15/255
    r = direct.align(reference, darker, cur.depth, K, np.eye(4))
    assert r.success
    a, b = r.brightness
    assert a == pytest.approx(0.8, abs=0.01) and b == pytest.approx(15 / 255, abs=0.01)
    assert pose_error(r.T_kf_cur, T_KF_CUR)[0] < 1e-3
    # photometric-only without the affine model is biased by the change: the model matters
    cfg = direct.AlignConfig(use_geometric=False, affine_brightness=False)
    ref = direct.prepare_reference(pair[0].image, pair[0].depth, K, cfg)
    plain = direct.align(ref, darker, None, K, np.eye(4), cfg)
    assert not plain.success or pose_error(plain.T_kf_cur, T_KF_CUR)[0] > 2 * pose_error(r.T_kf_cur, T_KF_CUR)[0]


# --- Jacobians (finite differences, float64 perturbations of the pose) ------------------------------


def _perturbed_residuals(level, stack, T_cur_kf, delta, cfg):
    from vo.align.result import se3_retract

    T = T_cur_kf @ se3_retract(delta[:3], delta[3:])
    return direct.evaluate_residuals(level, stack, T, (1.0, 0.0), cfg, with_jacobians=False)


def test_geometric_jacobian_matches_finite_differences(pair, reference):
    _, cur = pair
    cfg = direct.AlignConfig()
    level = reference.levels[1]
    stack = direct.prepare_frame(cur.image, cur.depth, K, cfg).stacks[1]
    T = invert_se3(T_KF_CUR)
    res = direct.evaluate_residuals(level, stack, T, (1.0, 0.0), cfg)
    eps = 1e-4
    J_num = np.zeros((len(level.points), 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        rp = _perturbed_residuals(level, stack, T, d, cfg).r_geo.astype(np.float64)
        rm = _perturbed_residuals(level, stack, T, -d, cfg).r_geo.astype(np.float64)
        J_num[:, k] = (rp - rm) / (2 * eps)
    m = res.m_geo
    J = res.J_geo[m, :6].astype(np.float64)
    rel = np.linalg.norm(J - J_num[m], axis=1) / np.maximum(np.linalg.norm(J_num[m], axis=1), 1e-9)
    # central-difference depth gradients vs the slope of bilinear interpolation: equal up to curvature
    assert np.median(rel) < 0.05, np.median(rel)


def test_photometric_jacobian_is_the_keyframe_warp_derivative(pair, reference):
    # Inverse compositional: J_photo is d I_kf(pi(exp(delta) X)) / d delta at delta = 0.
    kf, _ = pair
    cfg = direct.AlignConfig()
    level = reference.levels[1]
    kf_stack = direct.prepare_frame(kf.image, None, K, cfg).stacks[1]
    eps = 1e-4
    J_num = np.zeros((len(level.points), 6))
    for k in range(6):
        d = np.zeros(6)
        d[k] = eps
        rp = _perturbed_residuals(level, kf_stack, np.eye(4), d, cfg).r_photo.astype(np.float64)
        rm = _perturbed_residuals(level, kf_stack, np.eye(4), -d, cfg).r_photo.astype(np.float64)
        J_num[:, k] = (rp - rm) / (2 * eps)
    m = level.photo_ok
    J = level.J_photo[m, :6].astype(np.float64)
    rel = np.linalg.norm(J - J_num[m], axis=1) / np.maximum(np.linalg.norm(J_num[m], axis=1), 1e-9)
    assert np.median(rel) < 0.05, np.median(rel)


# --- information matrix ------------------------------------------------------------------------------


def test_information_is_the_gauss_newton_hessian_under_gtsam_right_perturbation(pair, reference):
    """Numerically differentiate the whitened residuals w.r.t. GTSAM's own chart of T_kf_cur
    (T = T_meas * Exp(xi), xi = (rot, trans)) and the brightness (a, b), marginalise (a, b): the result
    must equal AlignResult.information."""
    _, cur = pair
    cfg = direct.AlignConfig()
    r = direct.align(reference, cur.image, cur.depth, K, np.eye(4), cfg)
    assert r.success
    level = reference.levels[0]
    stack = direct.prepare_frame(cur.image, cur.depth, K, cfg).stacks[0]
    a0, b0 = r.brightness
    res0 = direct.evaluate_residuals(level, stack, invert_se3(r.T_kf_cur), (a0, b0), cfg)
    sc = direct.robust_scales(res0, cfg)
    w_photo, w_geo = direct.residual_weights(res0, sc, cfg)
    lam = direct.brightness_prior_weight(res0, sc, cfg)
    pose_meas = gtsam.Pose3(r.T_kf_cur)

    def whitened(p):
        T_kf_cur = pose_meas.compose(gtsam.Pose3.Expmap(p[:6])).matrix()
        res = direct.evaluate_residuals(level, stack, invert_se3(T_kf_cur), (p[6], p[7]), cfg, with_jacobians=False)
        prior = np.sqrt(lam) * np.array([p[6] - 1.0, p[7]])
        return np.concatenate([np.sqrt(w_photo) * res.r_photo, np.sqrt(w_geo) * res.r_geo, prior]).astype(np.float64)

    p0 = np.array([0, 0, 0, 0, 0, 0, a0, b0], dtype=np.float64)
    eps = np.array([1e-4] * 6 + [1e-4, 1e-4])
    J = np.zeros((len(whitened(p0)), 8))
    for k in range(8):
        d = np.zeros(8)
        d[k] = eps[k]
        J[:, k] = (whitened(p0 + d) - whitened(p0 - d)) / (2 * eps[k])
    H = J.T @ J
    info_num = H[:6, :6] - H[:6, 6:] @ np.linalg.solve(H[6:, 6:], H[6:, :6])
    info = r.information
    scale = np.sqrt(np.outer(np.diag(info_num), np.diag(info_num)))
    err = np.abs(info - info_num) / scale
    assert err.max() < 0.1, np.round(err, 3)
    # the same matrix in the wrong tangent order (trans, rot) does not match: the test can fail
    swapped = np.roll(np.roll(info, 3, 0), 3, 1)
    assert (np.abs(swapped - info_num) / scale).max() > 0.5


# --- robustness: failures are reported, never a NaN pose ---------------------------------------------


def _assert_failed_cleanly(r, init):
    assert not r.success and r.reason != "ok"
    np.testing.assert_array_equal(r.T_kf_cur, init)
    assert np.all(np.isfinite(r.T_kf_cur)) and np.all(r.information == 0)


def test_random_images_fail_without_nan(reference):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, size=(scenes.H, scenes.W, 3), dtype=np.uint8)
    dep = rng.uniform(1.0, 5.0, size=(scenes.H, scenes.W)).astype(np.float32)
    init = _noisy(np.eye(4), 3, 0.01, 0.5)
    _assert_failed_cleanly(direct.align(reference, img, dep, K, init), init)
    _assert_failed_cleanly(direct.align(reference, img, None, K, init), init)


def test_no_overlap_fails_without_nan(pair, reference):
    _, cur = pair
    # the guess puts the current camera looking backwards: no keyframe point is in front of it
    behind = scenes.pose((0, 180, 0), (0, 0, 0))
    r = direct.align(reference, cur.image, cur.depth, K, behind)
    _assert_failed_cleanly(r, behind)
    assert r.reason == "too_few_pixels"
    # a view of the other side of the room: the images do not overlap
    scene = scenes.Scene()
    away = scene.render(scenes.pose((0, 180, 0), (0, 0, 1.0)))
    _assert_failed_cleanly(direct.align(reference, away.image, away.depth, K, np.eye(4)), np.eye(4))


def test_nan_guess_and_empty_keyframe(pair, reference):
    kf, cur = pair
    nan_guess = np.full((4, 4), np.nan)
    r = direct.align(reference, cur.image, cur.depth, K, nan_guess)
    assert not r.success and r.reason == "not_finite" and np.all(np.isfinite(r.T_kf_cur))
    empty = direct.prepare_reference(kf.image, np.zeros_like(kf.depth), K)
    assert all(len(level.points) == 0 for level in empty.levels)
    _assert_failed_cleanly(direct.align(empty, cur.image, cur.depth, K, np.eye(4)), np.eye(4))


def test_lambda_blow_up_is_a_failure_not_ok(pair, reference, monkeypatch):
    """A cost no step can lower (here: every trial step is made to look worse) ends as no_descent.
    The numpy reference (the compiled loop is the same logic: tests/vo/test_align_kernels.py)."""
    _, cur = pair
    cfg = direct.AlignConfig(lm_lambda_max=1e-2, backend="numpy")
    real_cost = direct._cost

    def worse(res, sc, ab, c, n):
        return real_cost(res, sc, ab, c, n) + 1.0  # trial costs (_cost; accepted states use _system) never improve

    monkeypatch.setattr(direct, "_cost", worse)
    init = _noisy(T_KF_CUR, 0, 0.02, 1.0)
    r = direct.align(reference, cur.image, cur.depth, K, init, cfg)
    assert not r.success and r.reason == "no_descent"
    np.testing.assert_array_equal(r.T_kf_cur, init)


def test_level_solve_statuses(pair, reference):
    _, cur = pair
    cfg = direct.AlignConfig()
    frame = direct.prepare_frame(cur.image, cur.depth, K, cfg)
    T = invert_se3(T_KF_CUR)
    out = direct.solve_level(reference.levels[0], frame.stacks[0], T, np.array([1.0, 0.0]), cfg, 10)
    assert out.status == "converged" and out.iterations <= 3  # starting at the solution
    behind = invert_se3(scenes.pose((0, 180, 0), (0, 0, 0)))
    out = direct.solve_level(reference.levels[0], frame.stacks[0], behind, np.array([1.0, 0.0]), cfg, 10)
    assert out.status == "too_few_pixels" and out.residuals is None
    # too few residuals at the finest level: a failure (no coarser state is returned)
    strict = direct.AlignConfig(min_level_points=2 * len(reference.levels[0].points) + 1)  # > photo + geo rows
    ref = direct.prepare_reference(pair[0].image, pair[0].depth, K, strict)
    r = direct.align(ref, cur.image, cur.depth, K, np.eye(4), strict)
    assert not r.success and r.reason == "too_few_pixels"


def test_lm_schedule_config_errors():
    with pytest.raises(ValueError, match="lm_lambda_decrease"):
        direct.AlignConfig(lm_lambda_decrease=1.5)
    with pytest.raises(ValueError, match="lm_lambda_min"):
        direct.AlignConfig(lm_lambda_init=1e4)
    with pytest.raises(ValueError, match="min_level_points"):
        direct.AlignConfig(min_level_points=3)
    with pytest.raises(ValueError, match="coarse_points_factor"):
        direct.AlignConfig(coarse_points_factor=1.5)


def test_prepared_frame_is_reused_only_for_equal_contents(pair, reference, monkeypatch):
    _, cur = pair
    calls = []
    real = direct.prepare_frame
    monkeypatch.setattr(direct, "prepare_frame", lambda *a, **k: calls.append(1) or real(*a, **k))
    monkeypatch.setattr(direct, "_LAST_FRAME", direct._FrameCache())
    image, depth = cur.image.copy(), cur.depth.copy()
    r1 = direct.align(reference, image, depth, K, np.eye(4))
    r2 = direct.align(reference, image, depth, K, np.eye(4))
    assert len(calls) == 1 and np.array_equal(r1.T_kf_cur, r2.T_kf_cur)
    depth[10:20, 10:20] += 0.5  # changed in place: prepared again
    direct.align(reference, image, depth, K, np.eye(4))
    assert len(calls) == 2
    direct.align(reference, image, None, K, np.eye(4))  # no depth: another frame
    direct.align(reference, image, depth, K * np.array([[1.01], [1], [1]]), np.eye(4))  # other K
    assert len(calls) == 4


# --- masks -------------------------------------------------------------------------------------------


def test_exclude_masks_remove_points(pair):
    kf, cur = pair
    cfg = direct.AlignConfig()
    left = np.zeros(kf.depth.shape, bool)
    left[:, : scenes.W // 2] = True
    ref_all = direct.prepare_reference(kf.image, kf.depth, K, cfg)
    ref_half = direct.prepare_reference(kf.image, kf.depth, K, cfg, exclude_mask=left)
    assert np.all(ref_half.levels[0].uv[:, 0] >= scenes.W // 2)
    assert len(ref_half.levels[0].points) < 0.6 * len(ref_all.levels[0].points)
    r_all = direct.align(ref_all, cur.image, cur.depth, K, np.eye(4), cfg)
    r_cur = direct.align(ref_all, cur.image, cur.depth, K, np.eye(4), cfg, exclude_mask=left)
    assert r_cur.success and r_cur.num_points < 0.7 * r_all.num_points
    assert pose_error(r_cur.T_kf_cur, T_KF_CUR)[0] < 1e-3
    # inlier/outlier masks: keyframe pixels of the selected points
    assert r_all.inlier_mask.shape == kf.depth.shape
    assert r_all.inlier_mask.sum() + r_all.outlier_mask.sum() == r_all.num_points
    assert not np.any(r_all.inlier_mask & r_all.outlier_mask)
    with pytest.raises(ValueError, match="exclude_mask"):
        direct.align(ref_all, cur.image, cur.depth, K, np.eye(4), cfg, exclude_mask=left[:-1])


# --- input and config errors ---------------------------------------------------------------------------


def test_bad_inputs_and_configs_are_clear_errors(pair):
    kf, cur = pair
    with pytest.raises(ValueError, match="K must be"):
        direct.prepare_reference(kf.image, kf.depth, np.eye(2))
    with pytest.raises(ValueError, match="depth shape"):
        direct.prepare_reference(kf.image, kf.depth[:-2], K)
    with pytest.raises(ValueError, match="needs a depth"):
        direct.prepare_reference(kf.image, None, K)
    with pytest.raises(ValueError, match="image"):
        direct.prepare_reference(np.zeros((4, 4, 2)), kf.depth, K)
    with pytest.raises(ValueError, match="iterations"):
        direct.AlignConfig(levels=5)
    with pytest.raises(ValueError, match="robust_loss"):
        direct.AlignConfig(robust_loss="l1")
    ref = direct.prepare_reference(kf.image, kf.depth, K)
    with pytest.raises(ValueError, match="differ in size"):
        direct.align(ref, cur.image[:-2], cur.depth[:-2], K, np.eye(4))


def test_config_round_trips_through_the_project_helpers(tmp_path):
    from scvo_base.config import load_config, save_config

    cfg = dataclasses.replace(direct.AlignConfig(), robust_loss="tukey", iterations=(3, 3, 3, 3))
    save_config(cfg, tmp_path / "align.yaml")
    assert load_config(direct.AlignConfig, tmp_path / "align.yaml") == cfg


# --- real data: 7-Scenes, registered sensor depth ------------------------------------------------------

# Pairs avoid frames 121->122, where the 7-Scenes ground truth jumps 3.6 cm (its largest step).
REAL_PAIRS = [(40, 41), (40, 45), (40, 50), (240, 241), (240, 245), (240, 250), (320, 325), (320, 330)]


@pytest.fixture(scope="module")
def seven_scenes(shared_data):
    from sequences import open_sequence

    return open_sequence(shared_data / "7scenes_redkitchen_0-499", size=(320, 256))


@pytest.mark.parametrize("i,j", REAL_PAIRS)
def test_real_pairs_recover_ground_truth_motion(seven_scenes, i, j):
    fi, fj = seven_scenes[i], seven_scenes[j]
    T_gt = invert_se3(fi.T_world_cam) @ fj.T_world_cam
    ref = direct.prepare_reference(fi.image, fi.depth, fi.K)
    init_errors = []
    for init in (np.eye(4), _noisy(T_gt, i + j, 0.02, 1.0)):
        r = direct.align(ref, fj.image, fj.depth, fj.K, init)
        dt, dr = pose_error(r.T_kf_cur, T_gt)
        dt0, dr0 = pose_error(init, T_gt)
        assert r.success, r.summary()
        assert dt < 0.015 and dr < 0.6, (i, j, dt, dr)
        assert dt < 0.6 * dt0 or dt0 < 0.01, (i, j, dt, dt0)  # clearly better than the guess
        init_errors.append(dt0)
    assert max(init_errors) > 0.01
