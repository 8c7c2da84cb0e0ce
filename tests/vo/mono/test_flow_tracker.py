"""FlowTracker on rendered views: known motions, the model choice, scale from depth, movers, fallbacks."""

import numpy as np
import pytest

from vo.align.result import pose_error
from vo.config import VOConfig
from vo.mono.tracker import FlowTracker


def _tracker(kf, sc, depth_units=1.0, **mono):
    cfg = VOConfig()
    for k, v in mono.items():
        setattr(cfg.mono, k, v)
    t = FlowTracker(cfg)
    d = kf.depth * depth_units
    t.set_keyframe(kf.image, d, sc.K, float(np.median(d[d > 0])))
    return t


def test_trajectory_and_model_switch(sc, scene):
    """A 2 mm step (no parallax: PnP), then 3 cm steps (essential matrix); depth in units 2x metres."""
    steps = [((0.05, 0.0, 0.0), (0.002, 0.0, 0.001))] + [((0.3, -0.4, 0.1), (0.03, -0.01, 0.02))] * 4
    kf = scene.render(np.eye(4))
    tr = _tracker(kf, sc, depth_units=2.0)
    T = np.eye(4)
    models = []
    for rv, t in steps:
        T = T @ sc.pose(rv, t)
        out = tr.track(scene.render(T).image)
        assert out.status == "ok"
        models.append(out.model)
        T_units = T.copy()
        T_units[:3, 3] *= 2.0  # the keyframe's depth units
        dt, dr = pose_error(out.T_kf_cur, T_units)
        assert dt < 0.03 * max(np.linalg.norm(T_units[:3, 3]), 0.05) + 0.002 and dr < 0.2, (out.model, dt, dr)
    assert models[0] == "pnp"
    assert models[-1] == "essential" and models.count("essential") >= 3
    rec = out.record()
    assert rec["model"] == "essential" and rec["scale"] == pytest.approx(np.linalg.norm(T_units[:3, 3]), rel=0.03)


def test_pure_rotation_is_not_an_essential_matrix(sc, scene):
    """Large flow from a 3 deg turn, no translation: the parallax criterion picks PnP."""
    kf = scene.render(np.eye(4))
    tr = _tracker(kf, sc)
    T = sc.pose((0.0, 3.0, 0.5), (0.0, 0.0, 0.0))
    out = tr.track(scene.render(T).image)
    assert out.model == "pnp" and out.status == "ok"
    dt, dr = pose_error(out.T_kf_cur, T)
    assert dt < 0.003 and dr < 0.1


def test_mover_excluded_and_masked(sc, scene):
    """A box moving through the view: masked in the keyframe and current frame, pose unaffected."""
    kf = scene.render(np.eye(4), sc.pose((0, 0, 0), (-0.5, -0.4, 1.5)))
    tr = _tracker(kf, sc)
    T = np.eye(4)
    for k in range(1, 4):
        T = T @ sc.pose((0.2, -0.3, 0.1), (0.025, -0.005, 0.015))
        cur = scene.render(T, sc.pose((0, 6 * k, 0), (-0.5 + 0.05 * k, -0.4, 1.5 - 0.03 * k)))
        out = tr.track(cur.image)
        assert out.status == "ok"
        dt, dr = pose_error(out.T_kf_cur, T)
        assert dt < 0.2 * np.linalg.norm(T[:3, 3]) and dr < 0.2, (out.model, dt, dr)  # a mover fills 24 % of the view
    assert out.mask_kf[kf.mover].mean() > 0.6
    assert out.mask_cur[cur.mover].mean() > 0.5
    from scipy.ndimage import binary_dilation

    assert out.mask_cur[~binary_dilation(cur.mover, iterations=12)].mean() < 0.02  # beyond the dilated border
    votes = tr.keyframe_mover_votes()
    assert votes[kf.mover].mean() > 0.6


def test_fallbacks_posenet_then_constant_velocity(sc, scene):
    """No texture to match: PoseNet's pose when one is given (computed only then), else lost."""
    kf = scene.render(np.eye(4))
    tr = _tracker(kf, sc)
    blank = np.full_like(kf.image, 128)
    calls = []
    T_pn = sc.pose((0, 0.5, 0), (0.01, 0, 0))
    out = tr.track(blank, None, lambda: calls.append(1) or T_pn)
    assert out.status == "posenet" and out.model == "posenet" and calls == [1]
    assert np.allclose(out.T_kf_cur, T_pn, atol=1e-9)
    out = tr.track(blank)
    assert out.status == "lost" and out.model == "constant_velocity" and tr.consecutive_lost == 1
    assert np.all(np.isfinite(out.T_kf_cur)) and out.result.reason in ("too_few_pixels", "low_inliers")
    # PoseNet is not evaluated when geometry holds
    tr2 = _tracker(kf, sc)
    out = tr2.track(scene.render(sc.pose((0.2, 0.2, 0), (0.03, 0, 0.02))).image, None, lambda: calls.append(2) or T_pn)
    assert out.status == "ok" and calls == [1]


def test_fallback_is_degraded(sc, scene):
    """A frame no geometric model holds for asks the loop for a rescue keyframe (``degraded``), and
    is tracked again from the new keyframe (the loop counts it once: test_flow_pipeline)."""
    kf = scene.render(np.eye(4))
    blank = np.full_like(kf.image, 128)
    T_pn = sc.pose((0, 0.5, 0), (0.01, 0, 0))
    tr = _tracker(kf, sc)
    out = tr.track(blank, None, T_pn)
    assert out.degraded and out.model == "posenet" and out.status == "posenet"
    tr.set_keyframe(kf.image, kf.depth, sc.K, float(np.median(kf.depth[kf.depth > 0])))
    out = tr.track(blank, None, T_pn)  # the same image again
    assert out.model == "posenet" and np.allclose(out.T_kf_cur, T_pn, atol=1e-9)
    assert not _tracker(kf, sc, rescue_on_fallback=False).track(blank, None, T_pn).degraded


def test_keyframe_hint_when_essential_inliers_fall(sc, scene):
    kf = scene.render(np.eye(4))
    cur = scene.render(sc.pose((0.3, -0.4, 0.1), (0.03, -0.01, 0.02))).image
    out = _tracker(kf, sc).track(cur)
    assert out.model == "essential" and out.keyframe_hint is None
    out = _tracker(kf, sc, keyframe_min_inlier_ratio=0.999).track(cur)
    assert out.model == "essential" and out.keyframe_hint == "inliers"
    # below keyframe_min_parallax_px the low inlier ratio makes no keyframe (E's direction is weak there)
    out = _tracker(kf, sc, keyframe_min_inlier_ratio=0.999, keyframe_min_parallax_px=out.parallax_px + 1).track(cur)
    assert out.model == "essential" and out.keyframe_hint is None


@pytest.mark.parametrize("memory", [1.0, 0.5, 0.0])
def test_keyframe_depth_propagates_the_keyframe_units(sc, scene, memory):
    """The next keyframe's DepthNet depth in other units (x3 here): scale propagation through the
    tracked matches brings it back into the keyframe's units (factor 1/3); ``keyframe_scale_memory``
    blends that with the network's own scale (factor 1)."""
    kf = scene.render(np.eye(4))
    T = sc.pose((0.3, -0.4, 0.1), (0.04, -0.01, 0.02))
    nxt = scene.render(T)
    tr = _tracker(kf, sc, depth_units=2.0, keyframe_scale_memory=memory)
    out = tr.track(nxt.image)
    assert out.model == "essential"
    d_in = nxt.depth * 3.0
    d_out, c_edge = tr.keyframe_depth(nxt.image, d_in)  # the keyframe's units are 2x metres
    ok = d_in > 0
    assert c_edge == 1.0 and np.median(d_out[ok] / d_in[ok]) == pytest.approx((2.0 / 3.0) ** memory, rel=0.02)
    d_out, c_edge = tr.keyframe_depth(kf.image, nxt.depth)  # an image it did not track: no measurement
    assert c_edge == 1.0 and np.allclose(d_out, nxt.depth)


@pytest.mark.parametrize("triangulated", [True, False])
def test_keyframe_depth_correction_both_ways(sc, triangulated):
    """Points seen from two poses, the new view's depth in units 3x the keyframe's: factor 1/3,
    from the triangulation (E poses) or from the keyframe depth moved by the pose (PnP poses)."""
    from vo.config import VOConfig
    from vo.mono.motion import project
    from vo.mono.scale import keyframe_depth_correction

    rng = np.random.default_rng(0)
    X = np.c_[rng.uniform(-1, 1, 400), rng.uniform(-0.8, 0.8, 400), rng.uniform(2, 5, 400)]
    T = sc.pose((1.0, -2.0, 0.5), (0.2, -0.05, 0.1))  # T_cur_kf
    Y = X @ T[:3, :3].T + T[:3, 3]
    K = np.asarray(sc.K, np.float64)
    a, b = project(X, K), project(Y, K)
    w, h = int(2 * K[0, 2]) + 1, int(2 * K[1, 2]) + 1
    depth_new = np.zeros((h, w))
    u, v = np.rint(b[:, 0]).astype(int), np.rint(b[:, 1]).astype(int)
    ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    depth_new[v[ok], u[ok]] = 3.0 * Y[ok, 2]
    est = keyframe_depth_correction(a, b, X[:, 2], T, depth_new, K, VOConfig().mono.scale, triangulated)
    assert est.valid and est.scale == pytest.approx(1 / 3, rel=0.02)


def test_edge_length_blend_meets_between_the_two_depths(sc, scene):
    """The new keyframe's depth in units 3x the keyframe's: with edge_length_blend 0.5 the edge's
    length is multiplied by sqrt(3) (halfway, in log space), the depth left as it is."""
    kf = scene.render(np.eye(4))
    nxt = scene.render(sc.pose((0.3, -0.4, 0.1), (0.04, -0.01, 0.02)))
    tr = _tracker(kf, sc, edge_length_blend=0.5)
    assert tr.track(nxt.image).model == "essential"
    d_out, c_edge = tr.keyframe_depth(nxt.image, nxt.depth * 3.0)
    assert np.allclose(d_out, nxt.depth * 3.0) and c_edge == pytest.approx(np.sqrt(3.0), rel=0.02)
