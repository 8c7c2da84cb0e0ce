"""Flow composition, the forward-backward check, grid matches."""

import cv2
import numpy as np

from vo.mono.config import FlowConfig
from vo.mono.correspondences import FlowChain, compose_flow, forward_backward_valid, klt_from_guess, refine_klt, sample_matches


def _const(h, w, du, dv):
    f = np.zeros((h, w, 2), np.float32)
    f[..., 0], f[..., 1] = du, dv
    return f


def test_compose_constant_flows():
    f = compose_flow(_const(40, 50, 2.0, -1.0), _const(40, 50, 0.5, 3.0))
    assert np.allclose(f[5:-5, 5:-5], [2.5, 2.0])


def test_forward_backward_rejects_bad_flow():
    h, w = 60, 80
    fwd = _const(h, w, 3.0, 1.0)
    bwd = _const(h, w, -3.0, -1.0)
    bwd[20:30, 30:40] += 4.0  # backward flow corrupted where the forward flow lands
    ok = forward_backward_valid(fwd, bwd, 1.0)
    lands = np.zeros((h, w), bool)
    lands[20 - 1 : 30 - 1, 30 - 3 : 40 - 3] = True  # pixels x with x + fwd inside the corrupted block
    assert not ok[lands[:, :] & np.pad(np.ones((h - 2, w - 6), bool), ((0, 2), (0, 6)))][2:-2].any()
    assert ok[5:15, 5:20].all()  # consistent elsewhere
    assert not ok[:, -3:].any()  # flow leaves the image


def test_chain_matches_rendered_motion(sc, scene):
    """Three small steps chained: keyframe pixels land where the true motion puts them."""
    T = [sc.pose((0.2 * k, -0.3 * k, 0.1 * k), (0.02 * k, -0.01 * k, 0.015 * k)) for k in range(4)]
    views = [scene.render(t) for t in T]
    chain = FlowChain(FlowConfig())
    chain.reset(views[0].image)
    for v in views[1:]:
        flow, valid, g = chain.peek(v.image)
        chain.commit(flow, valid, g)
    m = sample_matches(flow, valid, views[0].depth, FlowConfig())
    assert len(m) >= 1000
    # the true positions
    K = sc.K
    X = np.stack([(m.pts_kf[:, 0] - K[0, 2]) / K[0, 0] * m.depth_kf, (m.pts_kf[:, 1] - K[1, 2]) / K[1, 1] * m.depth_kf, m.depth_kf], 1)
    T_cur_kf = np.linalg.inv(T[-1])
    Y = X @ T_cur_kf[:3, :3].T + T_cur_kf[:3, 3]
    uv = np.stack([K[0, 0] * Y[:, 0] / Y[:, 2] + K[0, 2], K[1, 1] * Y[:, 1] / Y[:, 2] + K[1, 2]], 1)
    err = np.linalg.norm(uv - m.pts_cur, axis=1)
    assert np.median(err) < 0.6 and np.mean(err < 1.5) > 0.9  # DIS chained: ~0.5 px
    r = refine_klt(chain.kf_gray, g, m, FlowConfig())
    keep = np.isin(m.pts_kf.view([("u", float), ("v", float)]), r.pts_kf.view([("u", float), ("v", float)])).ravel()
    err_klt = np.linalg.norm(uv[keep] - r.pts_cur, axis=1)
    assert len(r) > 0.9 * len(m)
    assert np.median(err_klt) < 0.15 and np.mean(err_klt < 1.5) > 0.93  # KLT from the keyframe: ~0.07 px


def test_grid_matches_skip_excluded_and_depthless():
    h, w = 64, 96
    flow = _const(h, w, 1.0, 0.0)
    valid = np.ones((h, w), bool)
    depth = np.ones((h, w), np.float32)
    depth[:, :20] = 0
    ex = np.zeros((h, w), bool)
    ex[30:, 50:] = True
    cfg = FlowConfig(grid_step_px=4, max_matches=10_000)
    m = sample_matches(flow, valid, depth, cfg, exclude=ex)
    assert (m.pts_kf[:, 0] >= 20).all()
    assert not ((m.pts_kf[:, 1] >= 30) & (m.pts_kf[:, 0] >= 50)).any()
    assert np.allclose(m.pts_cur - m.pts_kf, [1.0, 0.0])
    assert len(sample_matches(flow, valid, depth, FlowConfig(grid_step_px=1, max_matches=500))) == 500


def test_klt_shift_check_measures_against_the_guess():
    """OpenCV writes KLT's result into the array of starting positions; the shift check must be
    measured against the guess, not against that overwritten array."""
    rng = np.random.default_rng(0)
    a = cv2.GaussianBlur(rng.uniform(0, 255, (64, 96)).astype(np.float32), (0, 0), 1.5).astype(np.uint8)
    b = np.roll(a, 2, axis=1)  # the true motion: 2 px to the right
    pts = np.array([[40.0, 30.0], [50.0, 25.0], [30.0, 40.0]])
    guess = pts + [0.8, 0.0]  # KLT has to move each point ~1.2 px from its guess
    p, ok = klt_from_guess(a, b, pts, guess, 9, 0, 0.5)
    assert not ok.any()  # moved farther than 0.5 px from the guess: dropped
    p, ok = klt_from_guess(a, b, pts, guess, 9, 0, 0.0)  # 0: no shift check
    assert ok.all()
    np.testing.assert_allclose(p, pts + [2.0, 0.0], atol=0.05)
