"""Known motions recovered by the essential-matrix and PnP branches (asymmetric K)."""

import numpy as np
import pytest

from vo.align.result import pose_error
from vo.mono.config import FlowConfig, MotionConfig, ScaleConfig
from vo.mono.correspondences import FlowChain, sample_matches
from vo.mono.motion import essential_motion, pnp_motion, rotation_compensated_parallax
from vo.mono.scale import scale_from_depth


def _points(rng, n=400):
    return np.stack([rng.uniform(-2, 2, n), rng.uniform(-1.5, 1.5, n), rng.uniform(2, 6, n)], 1)


def _project(X, K):
    return np.stack([K[0, 0] * X[:, 0] / X[:, 2] + K[0, 2], K[1, 1] * X[:, 1] / X[:, 2] + K[1, 2]], 1)


def _exact(sc, T_cur_kf, seed=0):
    rng = np.random.default_rng(seed)
    X = _points(rng)
    Y = X @ T_cur_kf[:3, :3].T + T_cur_kf[:3, 3]
    return _project(X, sc.K), _project(Y, sc.K), X[:, 2]


def _dir_err_deg(a, b):
    return np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def test_essential_exact_matches_asymmetric_K(sc):
    T = sc.pose((2.0, -3.0, 1.0), (0.3, -0.1, 0.5))
    p0, p1, _ = _exact(sc, T)
    e = essential_motion(p0, p1, sc.K, MotionConfig())
    assert e is not None and e.inlier_ratio > 0.98
    assert pose_error(e.T_cur_kf, np.block([[T[:3, :3], T[:3, 3:] / np.linalg.norm(T[:3, 3])], [np.zeros((1, 3)), 1]]))[1] < 0.01
    assert _dir_err_deg(e.T_cur_kf[:3, 3], T[:3, 3]) < 0.05
    assert abs(np.linalg.norm(e.T_cur_kf[:3, 3]) - 1) < 1e-9


def test_essential_rejects_outliers(sc):
    T = sc.pose((-1.0, 2.0, 0.0), (-0.2, 0.05, 0.4))
    p0, p1, _ = _exact(sc, T, seed=1)
    rng = np.random.default_rng(2)
    bad = rng.random(len(p1)) < 0.3
    p1 = p1.copy()
    p1[bad] += rng.uniform(-30, 30, (bad.sum(), 2))
    e = essential_motion(p0, p1, sc.K, MotionConfig())
    assert e is not None
    assert (e.inliers & bad).sum() <= 0.05 * bad.sum()
    assert _dir_err_deg(e.T_cur_kf[:3, 3], T[:3, 3]) < 0.5


def test_rotation_compensated_parallax_is_zero_for_pure_rotation(sc):
    T = sc.pose((3.0, -4.0, 2.0), (0, 0, 0))
    p0, p1, _ = _exact(sc, T)
    assert np.median(np.linalg.norm(p1 - p0, axis=1)) > 10  # large flow ...
    assert np.median(rotation_compensated_parallax(p0, p1, T[:3, :3], sc.K)) < 1e-6  # ... no parallax


def test_scale_recovered_from_depth_in_other_units(sc):
    """Network depth in units 2.5x the metric ones, 20 % of it wrong: the step is 2.5 |t|."""
    T = sc.pose((1.0, 2.0, 0.0), (0.2, 0.0, 0.3))
    p0, p1, z = _exact(sc, T, seed=3)
    e = essential_motion(p0, p1, sc.K, MotionConfig())
    rng = np.random.default_rng(4)
    d = 2.5 * z * np.where(rng.random(len(z)) < 0.2, rng.uniform(0.3, 3, len(z)), 1.0)
    s = scale_from_depth(p0[e.inliers], p1[e.inliers], d[e.inliers], e.T_cur_kf, sc.K, ScaleConfig())
    assert s.valid
    assert s.scale == pytest.approx(2.5 * np.linalg.norm(T[:3, 3]), rel=0.01)


def test_scale_invalid_when_depth_disagrees_with_geometry(sc):
    T = sc.pose((0, 0, 0), (0.3, 0.0, 0.1))
    p0, p1, z = _exact(sc, T, seed=5)
    e = essential_motion(p0, p1, sc.K, MotionConfig())
    d = z * np.array([0.25, 1.0, 4.0])[np.arange(len(z)) % 3]  # a third right, a third 4x too near, a third 4x too far
    assert not scale_from_depth(p0[e.inliers], p1[e.inliers], d[e.inliers], e.T_cur_kf, sc.K, ScaleConfig()).valid


def _rendered_matches(sc, scene, T_kf_cur, depth_units=1.0):
    kf = scene.render(np.eye(4))
    cur = scene.render(T_kf_cur)
    chain = FlowChain(FlowConfig())
    chain.reset(kf.image)
    flow, valid, _ = chain.peek(cur.image)
    return sample_matches(flow, valid, kf.depth * depth_units, FlowConfig()), kf


def test_essential_branch_on_rendered_views(sc, scene):
    T_kf_cur = sc.pose((0.8, -1.2, 0.4), (0.12, -0.03, 0.10))
    T_cur_kf = np.linalg.inv(T_kf_cur)
    m, _ = _rendered_matches(sc, scene, T_kf_cur)
    assert len(m) > 1000
    e = essential_motion(m.pts_kf, m.pts_cur, sc.K, MotionConfig())
    assert e is not None and e.inlier_ratio > 0.7 and e.parallax_px > 3
    R_err = pose_error(np.block([[e.T_cur_kf[:3, :3], np.zeros((3, 1))], [np.zeros((1, 3)), 1]]),
                       np.block([[T_cur_kf[:3, :3], np.zeros((3, 1))], [np.zeros((1, 3)), 1]]))[1]
    assert R_err < 0.15
    assert _dir_err_deg(e.T_cur_kf[:3, 3], T_cur_kf[:3, 3]) < 3.0
    s = scale_from_depth(m.pts_kf[e.inliers], m.pts_cur[e.inliers], m.depth_kf[e.inliers], e.T_cur_kf, sc.K, ScaleConfig())
    assert s.valid and s.scale == pytest.approx(np.linalg.norm(T_cur_kf[:3, 3]), rel=0.05)


def test_pnp_branch_on_rendered_views_small_motion(sc, scene):
    """1 cm and half a degree: too little parallax for E, PnP on the keyframe depth recovers it."""
    T_kf_cur = sc.pose((0.3, -0.5, 0.2), (0.01, 0.004, -0.006))
    m, _ = _rendered_matches(sc, scene, T_kf_cur)
    e = essential_motion(m.pts_kf, m.pts_cur, sc.K, MotionConfig())
    assert e is None or e.parallax_px < MotionConfig().min_parallax_px
    p = pnp_motion(m.pts_kf, m.depth_kf, m.pts_cur, sc.K, MotionConfig())
    assert p is not None and p.inlier_ratio > 0.8
    dt, dr = pose_error(np.linalg.inv(p.T_cur_kf), T_kf_cur)
    assert dt < 0.004 and dr < 0.1


def test_translation_given_rotation_from_depth(sc):
    """E's rotation kept, the translation from keyframe depth (in its units), outliers down-weighted."""
    from vo.mono.motion import translation_given_rotation

    T = sc.pose((1.0, -2.0, 0.5), (0.02, -0.01, 0.03))
    p0, p1, z = _exact(sc, T, seed=7)
    d = 3.0 * z  # network units: 3x metres
    p1 = p1.copy()
    p1[:40] += 15.0  # 10 % gross outliers
    r = translation_given_rotation(p0, d, p1, T[:3, :3], sc.K, MotionConfig())
    assert r is not None and r.inlier_ratio > 0.85 and not r.inliers[:40].any()
    assert np.allclose(r.T_cur_kf[:3, 3], 3.0 * T[:3, 3], atol=1e-4)
    assert np.allclose(r.T_cur_kf[:3, :3], T[:3, :3])


def test_rotation_from_bearings_exact_for_pure_rotation(sc):
    from vo.mono.motion import rotation_from_bearings

    T = sc.pose((2.0, -4.0, 1.5), (0.0, 0.0, 0.0))
    p0, p1, _ = _exact(sc, T, seed=8)
    p1 = p1.copy()
    p1[:30] += 25.0
    assert np.allclose(rotation_from_bearings(p0, p1, sc.K), T[:3, :3], atol=1e-4)


def _span_frame(sc, T_cur_kf, uv, Z, d_net, cfg):
    """The E-branch quantities of one frame of a span: (its own scale estimate, its SpanFrame)."""
    from vo.mono.scale import SpanFrame, scale_and_depths

    X = np.linalg.solve(sc.K, np.concatenate([uv, np.ones((len(uv), 1))], 1).T).T * Z[:, None]
    p1 = _project(X @ T_cur_kf[:3, :3].T + T_cur_kf[:3, 3], sc.K)
    e = essential_motion(uv, p1, sc.K, MotionConfig())
    inl = e.inliers
    s, z, ok = scale_and_depths(uv[inl], p1[inl], d_net[inl], e.T_cur_kf, sc.K, cfg)
    return s, SpanFrame.of(uv[inl], z, ok, 320, s.scale)


def test_span_step_factors_undo_the_flat_depth_bias_of_short_baselines(sc):
    """A network depth much flatter than the scene (d ~ Z^0.5) and a short first step whose angle
    test keeps only the near points: the frames' own ratios disagree with the true ratio of their
    baselines, the span factors restore it (and keep the span's last frame as it is)."""
    from vo.mono.scale import span_step_factors

    rng = np.random.default_rng(7)
    uv = np.stack(np.meshgrid(np.arange(8, 312, 6), np.arange(8, 232, 6)), -1).reshape(-1, 2).astype(np.float64)
    Z = np.exp(rng.uniform(np.log(2.0), np.log(40.0), len(uv)))  # near and far points
    d_net = 0.2 * Z**0.5
    cfg = ScaleConfig()
    short, long_ = sc.pose((0.5, -0.3, 0.2), (0.02, -0.01, 0.25)), sc.pose((1.5, -1.0, 0.6), (0.06, -0.03, 1.0))
    s1, f1 = _span_frame(sc, short, uv, Z, d_net, cfg)
    s2, f2 = _span_frame(sc, long_, uv, Z, d_net, cfg)
    true_ratio = np.linalg.norm(short[:3, 3]) / np.linalg.norm(long_[:3, 3])
    assert s1.valid and s2.valid
    assert s1.scale / s2.scale > 1.15 * true_ratio  # the short step's own length is too long
    (c,) = span_step_factors(f2, [f1], cfg.min_points)
    assert c is not None
    assert c * s1.scale / s2.scale == pytest.approx(true_ratio, rel=0.01)
    # no common points: no factor
    empty = type(f1)(np.zeros(0, np.int64), np.zeros(0), s1.scale)
    assert span_step_factors(f2, [empty], cfg.min_points) == [None]
