"""The flow mover mask catches an independently moving box, not the static room."""

import numpy as np

from vo.mono.config import FlowConfig, FlowMaskConfig
from vo.mono.correspondences import FlowChain
from vo.mono.movers import carry_mask, flow_mover_mask, rigid_flow


def test_rigid_flow_of_identity_is_zero(sc, scene):
    v = scene.render(np.eye(4))
    f, ok = rigid_flow(v.depth, np.eye(4), sc.K)
    assert ok[v.depth > 0].all() and np.abs(f).max() < 1e-4


def test_mover_mask_catches_moving_box(sc, scene):
    T_kf_cur = sc.pose((0.5, -0.8, 0.3), (0.03, -0.01, 0.02))
    kf = scene.render(np.eye(4), sc.pose((0, 0, 0), (-0.5, -0.4, 1.5)))
    cur = scene.render(T_kf_cur, sc.pose((0, 8, 0), (-0.43, -0.4, 1.45)))  # the box moved 7 cm and turned
    chain = FlowChain(FlowConfig())
    chain.reset(kf.image)
    flow, valid, _ = chain.peek(cur.image)
    mask = flow_mover_mask(flow, valid, kf.depth, np.linalg.inv(T_kf_cur), sc.K, FlowMaskConfig())
    assert kf.mover.mean() > 0.05
    assert mask[kf.mover].mean() > 0.6  # most of the mover
    static = ~kf.mover & (kf.depth > 0)
    # the static room is not flagged (beyond the dilation at the mover's border)
    from scipy.ndimage import binary_dilation

    far = static & ~binary_dilation(kf.mover, iterations=12)
    assert mask[far].mean() < 0.01
    # carried into the current frame: it covers the mover there
    mc = carry_mask(mask, flow)
    assert mc[cur.mover].mean() > 0.5


def test_no_movers_no_mask(sc, scene):
    T_kf_cur = sc.pose((0.5, -0.8, 0.3), (0.05, -0.02, 0.03))
    kf, cur = scene.render(np.eye(4)), scene.render(T_kf_cur)
    chain = FlowChain(FlowConfig())
    chain.reset(kf.image)
    flow, valid, _ = chain.peek(cur.image)
    # depth 10 % wrong in a smooth way (a network's error): still no mover
    h, w = kf.depth.shape
    d = kf.depth * (1 + 0.1 * np.linspace(-1, 1, w)[None, :]).astype(np.float32)
    mask = flow_mover_mask(flow, valid, d, np.linalg.inv(T_kf_cur), sc.K, FlowMaskConfig())
    assert mask.mean() < 0.01
