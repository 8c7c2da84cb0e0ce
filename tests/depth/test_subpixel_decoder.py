"""depth.subpixel_decoder: the decoder without upsampled maps gives DepthNet's outputs exactly."""

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from depth import DepthNet, ModelConfig
from depth.inference_opt import optimize_for_inference
from depth.subpixel_decoder import SubpixelDecoder, UpsampleConv, subpixel_decoder


@pytest.mark.parametrize("c_skip", [0, 3])
def test_upsample_conv_equals_upsample_concat_conv(c_skip):
    """float64, a non-square map with an odd side, random weights: the reflect-padded 3x3 conv of
    the upsampled map (and the skip) to rounding, borders included."""
    torch.manual_seed(0)
    c_up, c_out, h, w = 4, 5, 5, 7
    conv = nn.Conv2d(c_up + c_skip, c_out, 3, padding=1, padding_mode="reflect").double()
    y = torch.randn(2, c_up, h, w, dtype=torch.float64)
    skip = torch.randn(2, c_skip, 2 * h, 2 * w, dtype=torch.float64) if c_skip else None
    up = F.interpolate(y, scale_factor=2.0, mode="nearest")
    expected = F.elu(conv(torch.cat([up, skip], 1) if c_skip else up))
    got = UpsampleConv(conv, c_up)(y, skip)
    assert got.shape == expected.shape == (2, c_out, 2 * h, 2 * w)
    torch.testing.assert_close(got, expected, rtol=1e-12, atol=1e-12)


def test_upsample_conv_refuses_other_convolutions():
    with pytest.raises(ValueError, match="reflect-padded"):
        UpsampleConv(nn.Conv2d(4, 4, 3, padding=1), 2)


def test_depth_net_with_the_rewritten_decoder_has_the_same_outputs():
    torch.manual_seed(1)
    net = DepthNet(ModelConfig(width=160, height=96, num_scales=4)).eval()
    x = torch.rand(2, 3, 96, 160)
    rewritten = subpixel_decoder(net)
    assert isinstance(rewritten.decoder, SubpixelDecoder) and not isinstance(net.decoder, SubpixelDecoder)
    with torch.inference_mode():
        torch.testing.assert_close(rewritten(x), net(x), rtol=1e-5, atol=0)
        feats = net.encode(x)
        for a, b in zip(rewritten.decoder(feats, all_scales=True), net.decoder(feats, all_scales=True)):
            torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)
        fast = optimize_for_inference(net)
        assert isinstance(fast.decoder, SubpixelDecoder)
        torch.testing.assert_close(fast(x.contiguous(memory_format=torch.channels_last)), net(x), rtol=1e-5, atol=0)
