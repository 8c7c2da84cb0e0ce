"""An inference rewrite of DepthNet's decoder with the same outputs: ``DepthDecoder.forward`` already
computes each level's upsample-concat-conv as a transposed convolution (``depth.upsample_conv``,
where the derivation is) from the 3x3 weights on every call; here the 4x4 weights are made once,
as modules (ConvTranspose2d + the skip's Conv2d), which is what the ONNX / OpenVINO export and
``optimize_for_inference`` take. Measured (320x256, batch 1, 2 threads), against the decoder with
upsampled maps: DepthNet 79.6 -> 70.6 ms in torch (fused, channels-last), 53.6 -> 46.8 ms with
OpenVINO int8; outputs equal to 4e-7 (tests/depth/test_subpixel_decoder.py).
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from depth.depth_net import DepthDecoder
from depth.upsample_conv import deconv_weight



class UpsampleConv(nn.Module):
    """ELU(conv3x3_reflect(cat(upsample2_nearest(y), skip))) of one decoder level, computed without
    the upsampled map. ``conv``: that level's 3x3 reflect-padded conv; ``c_up``: channels of y.
    The same arithmetic as ``depth.upsample_conv.upsample_concat_conv``, kept as modules: their ONNX
    node names (``/decoder/up.N/skip/...``) are what the int8 scopes of ``depth.openvino_backend`` match."""

    def __init__(self, conv: nn.Conv2d, c_up: int):
        super().__init__()
        if conv.kernel_size != (3, 3) or conv.padding != (1, 1) or conv.padding_mode != "reflect" or conv.stride != (1, 1):
            raise ValueError("UpsampleConv rewrites a 3x3, stride-1, reflect-padded convolution only")
        w = conv.weight.detach()
        w_up, w_skip = w[:, :c_up], w[:, c_up:]
        c_out = w.shape[0]
        # padding=3 on the replicate-padded input: output row o = 2 i' - 3 + k lands on 2r + a
        self.deconv = nn.ConvTranspose2d(c_up, c_out, 4, stride=2, padding=3, bias=False, dtype=w.dtype)
        self.deconv.weight.data.copy_(deconv_weight(w_up))
        self.skip = None
        if w_skip.shape[1] > 0:
            self.skip = nn.Conv2d(w_skip.shape[1], c_out, 3, padding=1, padding_mode="reflect", bias=False, dtype=w.dtype)
            self.skip.weight.data.copy_(w_skip)
        self.bias = nn.Parameter(conv.bias.detach().clone().view(1, -1, 1, 1), requires_grad=False)

    def forward(self, y: torch.Tensor, skip: torch.Tensor | None) -> torch.Tensor:
        out = self.deconv(F.pad(y, (1, 1, 1, 1), mode="replicate")) + self.bias
        if self.skip is not None:
            out = out + self.skip(skip)
        return F.elu(out)


class SubpixelDecoder(nn.Module):
    """``depth.depth_net.DepthDecoder``'s forward (same outputs to float rounding) with every
    upsample-concat-conv as an ``UpsampleConv`` whose 4x4 weights are made once. Inference only."""

    _head = DepthDecoder._head  # the sigmoid heads, unchanged

    def __init__(self, decoder: DepthDecoder):
        super().__init__()
        decoder = copy.deepcopy(decoder).eval()
        self.num_scales = decoder.num_scales
        self.upconv0 = decoder.upconv0
        self.up = nn.ModuleList(UpsampleConv(decoder.upconv1[i][0], decoder.upconv0[i][0].out_channels)
                                for i in range(len(decoder.upconv1)))
        self.dispconv = decoder.dispconv

    def forward(self, features: list[torch.Tensor], all_scales: bool = True) -> list[torch.Tensor]:
        x = features[-1]
        out: list[torch.Tensor] = []
        for i in range(len(self.upconv0) - 1, -1, -1):
            x = self.up[i](self.upconv0[i](x), features[i - 1] if i > 0 else None)
            if i < self.num_scales and (all_scales or i == 0):
                out.append(self._head(i, x))
        return out[::-1]


def subpixel_decoder(depth_net: nn.Module) -> nn.Module:
    """A copy of ``depth_net`` (eval mode) whose decoder is a ``SubpixelDecoder``; inference only."""
    net = copy.deepcopy(depth_net).eval()
    net.decoder = SubpixelDecoder(net.decoder)
    return net
