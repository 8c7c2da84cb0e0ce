"""The compiled aligner kernels (vo/align/kernels.py) against the numpy reference in vo/align/direct.py:
residuals, Jacobians, robust cost and normal equations, whole level solves and alignments, on real
7-Scenes pairs and the synthetic scene, with and without masks, brightness change and depth."""

import dataclasses
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from sequences import open_sequence
from vo.align import direct
from vo.align.result import invert_se3, pose_error

_spec = importlib.util.spec_from_file_location("vo_align_scenes", Path(__file__).with_name("align_scenes.py"))
scenes = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(scenes)

NUMBA = direct.AlignConfig(backend="numba")
NUMPY = direct.AlignConfig(backend="numpy")


@pytest.fixture(scope="module")
def real_pair(shared_data):
    seq = open_sequence(shared_data / "7scenes_redkitchen_0-499", size=(320, 256), end=12)
    kf, cur = seq[0], seq[10]  # ~10 frames apart: a few cm and degrees
    T_kf_cur = invert_se3(kf.T_world_cam) @ cur.T_world_cam
    return kf, cur, np.asarray(seq.K, np.float64), T_kf_cur


@pytest.fixture(scope="module")
def prepared(real_pair):
    kf, cur, K, _ = real_pair
    # an exclude mask over a block of the keyframe and the current frame, as the VO loop's movers
    ex = np.zeros(kf.depth.shape, bool)
    ex[40:120, 200:300] = True
    ref = direct.prepare_reference(kf.image, kf.depth, K, NUMBA, exclude_mask=ex)
    frame = direct.prepare_frame(cur.image, cur.depth, K, NUMBA)
    return ref, frame, ex


def _residuals(cfg, ref, frame, lvl, T, ab, exclude=None, with_jacobians=True):
    return direct.evaluate_residuals(ref.levels[lvl], frame.stacks[lvl], T, ab, cfg, exclude, with_jacobians)


@pytest.mark.parametrize("lvl", [0, 1, 3])
@pytest.mark.parametrize("masked", [False, True])
def test_residuals_and_jacobians_equal_numpy(real_pair, prepared, lvl, masked):
    ref, frame, ex = prepared
    T = invert_se3(real_pair[3]) @ scenes.pose((0.5, -0.3, 0.2), (0.01, 0.0, -0.01))  # near the truth, not at it
    exclude = direct._pool_mask(ex, 4)[lvl] if masked else None
    ab = (1.07, -0.02)  # a brightness change: the IC pose columns scale with a
    a = _residuals(NUMBA, ref, frame, lvl, T, ab, exclude)
    b = _residuals(NUMPY, ref, frame, lvl, T, ab, exclude)
    np.testing.assert_array_equal(a.valid, b.valid)
    np.testing.assert_array_equal(a.m, b.m)
    assert a.m_photo.sum() > 50 and a.m_geo.sum() > 50
    if masked and lvl < 3:
        assert a.valid.sum() < _residuals(NUMBA, ref, frame, lvl, T, ab).valid.sum()  # the mask removed points
    # the numpy version projects in float32 (~2e-5 px at u ~ 300): residuals agree to that, times the gradient
    np.testing.assert_allclose(a.r, b.r, rtol=1e-4, atol=3e-5)
    m = a.m
    scale = np.abs(b.J[m]).max(axis=0) + 1e-12  # per column: the columns differ by orders of magnitude
    assert np.abs(a.J[m] - b.J[m]).max() < 1e-3 * scale.max()
    np.testing.assert_allclose(a.J[m] / scale, b.J[m] / scale, atol=1e-4)
    # without Jacobians: the same residuals
    c = _residuals(NUMBA, ref, frame, lvl, T, ab, exclude, with_jacobians=False)
    assert c.J is None
    np.testing.assert_array_equal(c.r, a.r)


@pytest.mark.parametrize("loss", ["cauchy", "huber", "tukey"])
def test_cost_and_normal_equations_equal_numpy(real_pair, prepared, loss):
    ref, frame, _ = prepared
    T = invert_se3(real_pair[3]) @ scenes.pose((1.0, 0.5, -0.5), (0.02, -0.01, 0.0))
    cfg_a = dataclasses.replace(NUMBA, robust_loss=loss)
    cfg_b = dataclasses.replace(NUMPY, robust_loss=loss)
    ab = (0.95, 0.01)
    res = _residuals(cfg_b, ref, frame, 0, T, ab)
    sc = direct.robust_scales(res, cfg_b)
    n_points = len(ref.levels[0].points)
    cost_a, H_a, g_a = direct._system(res, sc, ab, cfg_a, n_points)
    cost_b, H_b, g_b = direct._system(res, sc, ab, cfg_b, n_points)
    assert cost_a == pytest.approx(cost_b, rel=1e-5)
    assert direct._cost(res, sc, ab, cfg_a, n_points) == pytest.approx(cost_a, rel=1e-9)
    np.testing.assert_allclose(H_a, H_b, rtol=1e-4, atol=1e-6 * np.abs(H_b).max())
    np.testing.assert_allclose(g_a, g_b, rtol=1e-4, atol=1e-6 * np.abs(g_b).max())


def test_system_without_affine_brightness_holds_it_fixed(real_pair, prepared):
    ref, frame, _ = prepared
    cfg = dataclasses.replace(NUMBA, affine_brightness=False)
    res = _residuals(cfg, ref, frame, 0, invert_se3(real_pair[3]), (1.0, 0.0))
    _, H, g = direct._system(res, direct.robust_scales(res, cfg), (1.0, 0.0), cfg, 1)
    np.testing.assert_array_equal(H[6:, 6:], np.eye(2))
    assert not H[:6, 6:].any() and not g[6:].any()


@pytest.mark.parametrize("lvl", [0, 2, 3])
def test_level_solve_equals_numpy(real_pair, prepared, lvl):
    ref, frame, ex = prepared
    T0 = invert_se3(real_pair[3]) @ scenes.pose((1.5, -1.0, 0.5), (0.02, 0.01, -0.015))
    outs = [
        direct.solve_level(ref.levels[lvl], frame.stacks[lvl], T0, np.array([1.0, 0.0]), cfg, 10, None, lvl)
        for cfg in (NUMBA, NUMPY)
    ]
    a, b = outs
    assert a.status == b.status and a.iterations == b.iterations, (a.status, b.status, a.iterations, b.iterations)
    dt, dr = pose_error(a.T_cur_kf, b.T_cur_kf)
    assert dt < 1e-5 and dr < 1e-3, (dt, dr)
    np.testing.assert_allclose(a.brightness, b.brightness, atol=1e-5)
    # medians of residuals that agree to float32 rounding (see above)
    assert a.scales.photo == pytest.approx(b.scales.photo, rel=1e-3)
    assert a.scales.geo == pytest.approx(b.scales.geo, rel=1e-3)
    np.testing.assert_array_equal(a.residuals.m, b.residuals.m)


def test_level_solve_statuses_match(real_pair, prepared):
    ref, frame, _ = prepared
    behind = scenes.pose((0, 180, 0), (0, 0, 0))  # everything behind the camera
    for cfg in (NUMBA, NUMPY):
        out = direct.solve_level(ref.levels[0], frame.stacks[0], behind, np.array([1.0, 0.0]), cfg, 10)
        assert out.status == "too_few_pixels" and out.residuals is None and out.iterations == 0
    T = invert_se3(real_pair[3])
    starts = [direct.solve_level(ref.levels[0], frame.stacks[0], T, np.array([1.0, 0.0]), cfg, 1) for cfg in (NUMBA, NUMPY)]
    assert starts[0].status == starts[1].status and starts[0].iterations == starts[1].iterations == 1


@pytest.mark.parametrize("setting", [{}, {"use_geometric": False}, {"use_photometric": False}, {"robust_loss": "huber"}])
def test_alignment_equals_numpy_and_recovers_the_motion(real_pair, setting):
    kf, cur, K, T_true = real_pair
    results = []
    for backend in ("numba", "numpy"):
        cfg = direct.AlignConfig(backend=backend, **setting)
        ref = direct.prepare_reference(kf.image, kf.depth, K, cfg)
        results.append(direct.align(ref, cur.image, cur.depth, K, np.eye(4), cfg))
    a, b = results
    assert a.success and b.success and a.reason == b.reason, (a.summary(), b.summary())
    dt, dr = pose_error(a.T_kf_cur, b.T_kf_cur)
    assert dt < 2e-5 and dr < 2e-3, (dt, dr)
    assert a.iterations == b.iterations
    # geometric residuals are weighed at a scale of ~5e-4: float32 rounding in the numpy version moves
    # their robust weights by a few 1e-3
    np.testing.assert_allclose(a.information, b.information, rtol=1e-2, atol=1e-4 * np.abs(b.information).max())
    assert pose_error(a.T_kf_cur, T_true)[0] < 0.02  # and the motion is the sensor's (ground truth)


def test_alignment_without_current_depth_equals_numpy(real_pair):
    kf, cur, K, _ = real_pair
    out = []
    for cfg in (NUMBA, NUMPY):
        ref = direct.prepare_reference(kf.image, kf.depth, K, cfg)
        out.append(direct.align(ref, cur.image, None, K, np.eye(4), cfg))
    assert out[0].success == out[1].success and out[0].reason == out[1].reason
    assert pose_error(out[0].T_kf_cur, out[1].T_kf_cur)[0] < 2e-5


def test_backend_is_checked():
    with pytest.raises(ValueError, match="backend"):
        direct.AlignConfig(backend="cuda")


def test_first_compilation_is_announced_once(monkeypatch, caplog):
    from vo.align import kernels

    monkeypatch.setattr(direct, "_KERNELS", None)
    monkeypatch.setattr(kernels, "is_compiled", lambda: False)
    with caplog.at_level("WARNING", logger="vo.align.direct"):
        assert direct._kernels() is kernels
        assert direct._kernels() is kernels
    msgs = [r.getMessage() for r in caplog.records if "compiling" in r.getMessage()]
    assert len(msgs) == 1 and kernels.cache_dir() in msgs[0]
    monkeypatch.setattr(direct, "_KERNELS", None)
    caplog.clear()
    monkeypatch.setattr(kernels, "is_compiled", lambda: True)
    direct._kernels()
    assert not caplog.records


def test_without_numba_the_numpy_version_runs(real_pair, monkeypatch, caplog):
    """numba missing (an exotic platform): one warning, then the numpy reference, same pose."""
    import sys

    kf, cur, K, _ = real_pair
    ref = direct.prepare_reference(kf.image, kf.depth, K, NUMBA)
    expected = direct.align(ref, cur.image, cur.depth, K, np.eye(4), NUMPY)
    monkeypatch.setattr(direct, "_KERNELS", None)
    monkeypatch.setitem(sys.modules, "vo.align.kernels", None)  # import fails as if numba were missing
    monkeypatch.delattr(sys.modules["vo.align"], "kernels", raising=False)  # (a submodule is also an attribute)
    with caplog.at_level("WARNING", logger="vo.align.direct"):
        r = direct.align(ref, cur.image, cur.depth, K, np.eye(4), NUMBA)
        direct.align(ref, cur.image, cur.depth, K, np.eye(4), NUMBA)
    assert sum("numba cannot be imported" in rec.getMessage() for rec in caplog.records) == 1
    np.testing.assert_allclose(r.T_kf_cur, expected.T_kf_cur, atol=1e-12)


def test_warm_up_compiles_once_and_the_loop_calls_it(monkeypatch):
    """The VO loop's direct tracker warms the kernels before its first frame (no frame's timing
    pays the compilation); the flow tracker only when it refines with the aligner."""
    from vo.config import VOConfig
    from vo.mono.tracker import FlowTracker
    from vo.tracker import Tracker

    calls = []
    monkeypatch.setattr(direct, "_WARM", False)
    real = direct.align_prepared
    monkeypatch.setattr(direct, "align_prepared", lambda *a, **k: calls.append(1) or real(*a, **k))
    direct.warm_up()
    direct.warm_up()
    assert len(calls) == 1 and direct._WARM
    seen = []
    import vo.mono.tracker as mono_tracker
    import vo.tracker as tracker

    monkeypatch.setattr(tracker, "warm_up", lambda cfg: seen.append("direct"))
    monkeypatch.setattr(mono_tracker, "warm_up", lambda cfg: seen.append("flow"))
    Tracker(VOConfig())
    FlowTracker(VOConfig(pose="flow"))
    assert seen == ["direct"]
    cfg = VOConfig(pose="flow")
    cfg.mono.refine = True
    FlowTracker(cfg)
    assert seen == ["direct", "flow"]
