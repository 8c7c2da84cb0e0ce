"""The plain reference implementation in benches/reference (the baseline of the speed ratios in
benches/bench_train.py and bench_depth.py) computes what scvo's optimised code computes: the same
objective (values and gradients, float32, to ~1e-5) on the same inputs, and the same network
outputs with the same weights. If an optimisation changes the numbers, these fail."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from benches.reference import RefDepthNet, RefPoseNet, load_scvo_weights, reference_objective  # noqa: E402
from depth import DepthNet, ModelConfig, PoseNet  # noqa: E402
from depth import geometry as g  # noqa: E402
from training.objective import TERMS, LossConfig, compute_objective  # noqa: E402

B, H, W, R = 2, 48, 64, 2


def _inputs(seed: int):
    gen = torch.Generator().manual_seed(seed)
    smooth = lambda x: torch.nn.functional.avg_pool2d(x, 5, 1, 2, count_include_pad=False)  # noqa: E731
    tgt = smooth(torch.rand(B, 3, H, W, generator=gen))
    refs = [smooth(torch.rand(B, 3, H, W, generator=gen)) for _ in range(R)]
    depth = lambda: (smooth(torch.rand(B, 1, H, W, generator=gen)) * 3 + 1).requires_grad_(True)  # noqa: E731
    depth_tgt, depth_refs = depth(), [depth() for _ in range(R)]
    vecs = [(torch.randn(B, 6, generator=gen) * 0.03).requires_grad_(True) for _ in range(2 * R)]
    pseudo = smooth(torch.rand(B, 1, H, W, generator=gen)) * 4 + 0.5
    pseudo[0, 0, :3, :5] = 0.0  # invalid teacher pixels
    K = torch.tensor([[55.0, 0.0, 31.2], [0.0, 52.0, 23.7], [0.0, 0.0, 1.0]])
    return tgt, refs, K, depth_tgt, depth_refs, vecs, pseudo


def _leaves(depth_tgt, depth_refs, vecs):
    return [depth_tgt, *depth_refs, *vecs]


@pytest.mark.parametrize("mode,automask,minrep", [("v3", True, True), ("v1", True, True), ("v3", False, True), ("v3", True, False)])
@pytest.mark.parametrize("seed", [0, 1])
def test_optimised_objective_equals_the_reference(mode, automask, minrep, seed):
    tgt, refs, K, depth_tgt, depth_refs, vecs, pseudo = _inputs(seed)
    cfg = LossConfig(mode=mode, ern_num_anchors=400, use_automask=automask, use_min_reprojection=minrep)

    def args():
        T = [g.pose_vec_to_mat(v) for v in vecs]
        return (tgt, refs, K, depth_tgt, depth_refs, T[:R], T[R:], pseudo if mode == "v3" else None, cfg)

    out = compute_objective(*args(), generator=torch.Generator().manual_seed(7))
    grads = torch.autograd.grad(out.total, _leaves(depth_tgt, depth_refs, vecs))
    total, terms = reference_objective(*args(), generator=torch.Generator().manual_seed(7))
    ref_grads = torch.autograd.grad(total, _leaves(depth_tgt, depth_refs, vecs))

    assert out.diagnostics["valid_fraction"] > 0.3  # the warps overlap: most pixels take part
    torch.testing.assert_close(out.total, total, rtol=1e-5, atol=1e-6)
    for t in TERMS:
        torch.testing.assert_close(out.terms[t], terms[t], rtol=1e-5, atol=1e-6, msg=lambda m: f"{t}: {m}")
    for a, b in zip(grads, ref_grads):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-4 * float(b.abs().max()))  # float rounding


def test_reference_rejects_configs_it_does_not_cover():
    tgt, refs, K, depth_tgt, depth_refs, vecs, pseudo = _inputs(0)
    T = [g.pose_vec_to_mat(v) for v in vecs]
    with pytest.raises(ValueError, match="reference objective"):
        reference_objective(tgt, refs, K, depth_tgt, depth_refs, T[:R], T[R:], pseudo, LossConfig(old_ranking_loss=True))


def test_reference_networks_compute_scvos_function():
    cfg = ModelConfig(width=96, height=64)
    torch.manual_seed(0)
    depth_net, pose_net = DepthNet(cfg), PoseNet(cfg)
    ref_d, ref_p = load_scvo_weights(RefDepthNet(cfg.num_scales), depth_net), load_scvo_weights(RefPoseNet(), pose_net)
    assert sum(p.numel() for p in ref_d.parameters()) == sum(p.numel() for p in depth_net.parameters())
    x, y = torch.rand(2, 3, 64, 96), torch.rand(2, 3, 64, 96)
    with torch.no_grad():
        for train in (True, False):
            for m in (depth_net, pose_net, ref_d, ref_p):
                m.train(train)
            d, rd = depth_net(x), ref_d(x)
            d, rd = (d, rd) if train else ([d], [rd])
            for a, b in zip(d, rd):
                torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(pose_net(x, y), ref_p(x, y), rtol=1e-5, atol=1e-7)
