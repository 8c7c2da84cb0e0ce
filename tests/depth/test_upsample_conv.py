"""depth.upsample_conv: DepthDecoder's upsample-concat-conv as a transposed conv is the paper's
function with the paper's gradients (float64), and DepthNet trains through it as through the
upsampled form."""

import pytest
import torch
import torch.nn.functional as F

from depth import DepthNet, ModelConfig
from depth.depth_net import DepthDecoder
from depth.upsample_conv import upsample_concat_conv


def _paper(y, skip, weight, bias):
    u = F.interpolate(y, scale_factor=2.0, mode="nearest")
    x = torch.cat([u, skip], 1) if skip is not None else u
    return F.conv2d(F.pad(x, (1, 1, 1, 1), mode="reflect"), weight, bias)


@pytest.mark.parametrize("c_skip", [0, 2])
def test_equals_the_upsampled_form_and_passes_gradcheck(c_skip):
    torch.manual_seed(0)
    c_up, c_out, h, w = 3, 2, 3, 4  # non-square, an odd side
    y = torch.randn(1, c_up, h, w, dtype=torch.float64, requires_grad=True)
    skip = torch.randn(1, c_skip, 2 * h, 2 * w, dtype=torch.float64, requires_grad=True) if c_skip else None
    weight = torch.randn(c_out, c_up + c_skip, 3, 3, dtype=torch.float64, requires_grad=True)
    bias = torch.randn(c_out, dtype=torch.float64, requires_grad=True)
    got = upsample_concat_conv(y, skip, weight, bias)
    assert got.shape == (1, c_out, 2 * h, 2 * w)
    torch.testing.assert_close(got, _paper(y, skip, weight, bias), rtol=1e-12, atol=1e-12)
    inputs = (y, skip, weight, bias) if c_skip else (y, weight, bias)
    fn = (lambda a, s, wt, b: upsample_concat_conv(a, s, wt, b)) if c_skip else \
        (lambda a, wt, b: upsample_concat_conv(a, None, wt, b))
    assert torch.autograd.gradcheck(fn, inputs)


def test_depth_net_gradients_equal_the_upsampled_decoders():
    """Every parameter's gradient of a loss on all four scales, float64, against the same network
    run with the decoder in its upsample + concatenate + conv form."""
    torch.manual_seed(1)
    net = DepthNet(ModelConfig(width=96, height=64, num_scales=4)).double().train()
    x = torch.rand(2, 3, 64, 96, dtype=torch.float64)

    def paper_forward(self, features, all_scales=True):
        h = features[-1]
        out = []
        for i in range(len(self.upconv0) - 1, -1, -1):
            conv = self.upconv1[i][0]
            h = F.elu(_paper(self.upconv0[i](h), features[i - 1] if i > 0 else None, conv.weight, conv.bias))
            if i < self.num_scales and (all_scales or i == 0):
                out.append(self._head(i, h))
        return out[::-1]

    def grads(forward):
        net.zero_grad(set_to_none=True)
        orig = DepthDecoder.forward
        DepthDecoder.forward = forward
        try:
            outs = net.decoder(net.encode(x), all_scales=True)
        finally:
            DepthDecoder.forward = orig
        sum(((o - 0.3) ** 2).mean() * (s + 1) for s, o in enumerate(outs)).backward()
        return {n: p.grad.clone() for n, p in net.named_parameters() if p.grad is not None}

    ours, paper = grads(DepthDecoder.forward), grads(paper_forward)
    assert ours.keys() == paper.keys() and any("upconv1" in n for n in ours)
    for name in ours:
        torch.testing.assert_close(ours[name], paper[name], rtol=1e-9, atol=1e-12, msg=name)
