"""An inference-only rewrite of DepthNet's decoder with the same outputs and ~22 % fewer
multiply-adds: each level's "nearest 2x upsampling, concatenation with the skip, conv3x3" becomes a
stride-2 transposed convolution of the low-resolution map plus the conv3x3 of the skip alone.

Why it is exact: after nearest upsampling u[2r + a] = y[r], so the three rows a 3x3 kernel (rows
W0, W1, W2) reads around output row 2r + a are (y[r-1], y[r], y[r]) for a = 0 and (y[r], y[r],
y[r+1]) for a = 1: per output phase a 2x2 kernel on y with rows [W0, W1 + W2] or [W0 + W1, W2],
likewise for columns, which is a transposed convolution with stride 2 and the 4x4 kernel whose rows
are [W2, W1 + W2, W0 + W1, W0]. The reflection padding of u by one pixel reads u[-1] = u[1] = y[0]
and u[2H] = u[2H-2] = y[H-1]: replicate padding of y. The upsampled channels then cost 4/9 of what
they did and the upsampled map is never written. Measured (320x256, batch 1, 2 threads): DepthNet
79.6 -> 70.6 ms in torch (fused, channels-last), 53.6 -> 46.8 ms with OpenVINO int8; outputs equal
to 4e-7 (tests/depth/test_subpixel_decoder.py).
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import nn

from depth.depth_net import DepthDecoder

# which rows of the 3x3 kernel add into each row of the equivalent 4x4 transposed-conv kernel
_ROWS = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 1.0], [1.0, 1.0, 0.0], [1.0, 0.0, 0.0]])


class UpsampleConv(nn.Module):
    """ELU(conv3x3_reflect(cat(upsample2_nearest(y), skip))) of one decoder level, computed without
    the upsampled map. ``conv``: that level's 3x3 reflect-padded conv; ``c_up``: channels of y."""

    def __init__(self, conv: nn.Conv2d, c_up: int):
        super().__init__()
        if conv.kernel_size != (3, 3) or conv.padding != (1, 1) or conv.padding_mode != "reflect" or conv.stride != (1, 1):
            raise ValueError("UpsampleConv rewrites a 3x3, stride-1, reflect-padded convolution only")
        w = conv.weight.detach()
        w_up, w_skip = w[:, :c_up], w[:, c_up:]
        c_out = w.shape[0]
        # padding=3 on the replicate-padded input: output row o = 2 i' - 3 + k lands on 2r + a
        self.deconv = nn.ConvTranspose2d(c_up, c_out, 4, stride=2, padding=3, bias=False, dtype=w.dtype)
        self.deconv.weight.data.copy_(torch.einsum("kp,ocpq,lq->cokl", _ROWS.to(w), w_up, _ROWS.to(w)))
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
    upsample-concat-conv replaced by an ``UpsampleConv``. Inference only: the training graph keeps
    the decoder as the paper's."""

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
