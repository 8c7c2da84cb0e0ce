"""Inference rewrites (conv+BN fusion, channels-last) must not change the networks' outputs."""

import pytest
import torch
from torch import nn

from depth import DepthNet, ModelConfig, PoseNet
from depth.inference_opt import fuse_conv_bn, optimize_for_inference, to_channels_last

CFG = ModelConfig(width=96, height=64)


def _with_trained_like_bn(net):
    """Random BN statistics and affine parameters, as after training (defaults would fuse trivially)."""
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.running_mean.copy_(torch.randn(m.num_features, generator=gen) * 0.3)
                m.running_var.copy_(torch.rand(m.num_features, generator=gen) + 0.5)
                m.weight.copy_(torch.rand(m.num_features, generator=gen) + 0.5)
                m.bias.copy_(torch.randn(m.num_features, generator=gen) * 0.1)
    return net.eval()


@pytest.fixture(scope="module")
def nets():
    torch.manual_seed(0)
    return _with_trained_like_bn(DepthNet(CFG)), _with_trained_like_bn(PoseNet(CFG))


def _inputs(b=2):
    gen = torch.Generator().manual_seed(5)
    return torch.rand(b, 3, 64, 96, generator=gen), torch.rand(b, 3, 64, 96, generator=gen)


def test_fusion_removes_every_batchnorm_and_keeps_outputs(nets):
    depth_net, pose_net = nets
    x, y = _inputs()
    fused_d, fused_p = fuse_conv_bn(depth_net), fuse_conv_bn(pose_net)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in fused_d.modules())
    assert not any(isinstance(m, nn.BatchNorm2d) for m in fused_p.modules())
    with torch.no_grad():
        ref_d, ref_p = depth_net(x), pose_net(x, y)
        torch.testing.assert_close(fused_d(x), ref_d, atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(fused_p(x, y), ref_p, atol=1e-6, rtol=1e-4)
    # the original is untouched (a copy was fused)
    assert sum(isinstance(m, nn.BatchNorm2d) for m in depth_net.modules()) == 20


def test_channels_last_and_full_optimisation_keep_outputs(nets):
    depth_net, pose_net = nets
    x, y = _inputs()
    opt_d, opt_p = optimize_for_inference(depth_net), optimize_for_inference(pose_net)
    assert opt_d.encoder.conv1.weight.is_contiguous(memory_format=torch.channels_last)
    xc, yc = (t.contiguous(memory_format=torch.channels_last) for t in (x, y))
    with torch.no_grad():
        torch.testing.assert_close(opt_d(xc), depth_net(x), atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(opt_p(xc, yc), pose_net(x, y), atol=1e-6, rtol=1e-4)
        # channels-last weights also accept ordinary contiguous input
        torch.testing.assert_close(opt_d(x), depth_net(x), atol=1e-4, rtol=1e-4)


def test_to_channels_last_is_in_place_layout_only():
    net = nn.Sequential(nn.Conv2d(3, 4, 3))
    w = net[0].weight.detach().clone()
    to_channels_last(net)
    assert net[0].weight.is_contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(net[0].weight.detach(), w, rtol=0, atol=0)


@pytest.mark.slow
def test_compiled_predictor_gives_the_eager_predictors_outputs(nets):
    """Inductor with freezing (opt-in ``compile=True``): same depth, descriptor and pose as eager."""
    import numpy as np

    from depth import DepthPredictor

    depth_net, pose_net = nets
    frames = np.random.default_rng(0).integers(0, 256, (2, 64, 96, 3), dtype=np.uint8)
    eager = DepthPredictor((depth_net, pose_net), device="cpu")
    compiled = DepthPredictor((depth_net, pose_net), device="cpu", compile=True)
    a, b = eager.predict(frames[:1], descriptor=True), compiled.predict(frames[:1], descriptor=True)
    np.testing.assert_allclose(b.depth, a.depth, rtol=1e-4)
    np.testing.assert_allclose(b.descriptor, a.descriptor, atol=1e-5)
    np.testing.assert_allclose(compiled.predict_poses(frames[1:], frames[:1]), eager.predict_poses(frames[1:], frames[:1]),
                               atol=1e-6)
    assert depth_net.training is False and not hasattr(depth_net, "_orig_mod")  # the caller's module is untouched


def test_compile_needs_the_torch_backend(nets):
    from depth import DepthPredictor

    with pytest.raises(ValueError, match="compile=True"):
        DepthPredictor(nets, device="cpu", optimize=False, compile=True)
