"""DepthNet: ResNet encoder + DispNet-style U-Net decoder (SC-DepthV3 / Monodepth2 layout).

Decoder: five levels from 1/32 to full resolution; at each, conv3x3+ELU, nearest 2x upsampling,
concatenation with the encoder skip, conv3x3+ELU (reflection padding, as the reference decoders);
the upsampling, concatenation and second conv run as one transposed conv plus the skip's conv
(``depth.upsample_conv``: the same function to float rounding, cheaper forward and backward).
A conv3x3 + sigmoid head at the ``num_scales`` finest levels gives x in (0, 1), mapped to depth by
``disparity_to_depth``: depth = 1 / (a x + b), a = 1/min_depth - 1/max_depth, b = 1/max_depth, so
x = 0 is max_depth and x = 1 is min_depth.
"""

from __future__ import annotations

import os

import torch
import torch.nn.functional as F
from torch import nn

from depth.config import ModelConfig
from depth.image_input import ImageNormalizer, _graph_capture, check_image
from depth.resnet import ResNetEncoder, load_imagenet_weights
from depth.upsample_conv import upsample_concat_conv

NUM_CH_DEC = (16, 32, 64, 128, 256)
# reflection padding needs >= 2 pixels at the 1/32 level
MIN_SIZE = 64


def _conv_elu(in_ch: int, out_ch: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(in_ch, out_ch, 3, padding=1, padding_mode="reflect"), nn.ELU(inplace=True))


class DepthDecoder(nn.Module):
    """U-Net decoder returning sigmoid maps, finest first: scale s has resolution (H / 2^s, W / 2^s)."""

    def __init__(self, num_ch_enc=(64, 64, 128, 256, 512), num_scales: int = 4, num_ch_dec=NUM_CH_DEC):
        super().__init__()
        if not 1 <= num_scales <= len(num_ch_dec):
            raise ValueError(f"num_scales must be in 1..{len(num_ch_dec)}, got {num_scales!r}")
        self.num_scales = num_scales
        levels = len(num_ch_dec)
        self.upconv0 = nn.ModuleList()
        self.upconv1 = nn.ModuleList()
        for i in range(levels):  # index = level, 0 = full resolution
            ch_in = num_ch_enc[-1] if i == levels - 1 else num_ch_dec[i + 1]
            self.upconv0.append(_conv_elu(ch_in, num_ch_dec[i]))
            ch_in = num_ch_dec[i] + (num_ch_enc[i - 1] if i > 0 else 0)
            self.upconv1.append(_conv_elu(ch_in, num_ch_dec[i]))
        self.dispconv = nn.ModuleList(
            nn.Conv2d(num_ch_dec[s], 1, 3, padding=1, padding_mode="reflect") for s in range(num_scales)
        )

    def forward(self, features: list[torch.Tensor], all_scales: bool = True) -> list[torch.Tensor]:
        x = features[-1]
        out: list[torch.Tensor] = []
        for i in range(len(self.upconv0) - 1, -1, -1):
            # upsample2_nearest -> cat(skip) -> conv3x3 -> ELU, computed without the upsampled map
            # (depth.upsample_conv: the same function, 16 % less DepthNet training time here)
            conv = self.upconv1[i][0]
            x = F.elu(upsample_concat_conv(self.upconv0[i](x), features[i - 1] if i > 0 else None, conv.weight, conv.bias))
            # at inference only the full-resolution head runs
            if i < self.num_scales and (all_scales or i == 0):
                out.append(self._head(i, x))
        return out[::-1]  # finest first

    def _head(self, i: int, x: torch.Tensor) -> torch.Tensor:
        if not torch.is_autocast_enabled(x.device.type):
            return torch.sigmoid(self.dispconv[i](x))
        # under autocast the head runs in float32: a bf16 output keeps ~3 significant digits, which
        # quantises depth and the normals taken from its finite differences (measured under CPU bf16:
        # L_N and L_ERN drifting 3-10 % above the float32 run, benches/check_bf16_curve.py)
        with torch.autocast(x.device.type, enabled=False):
            return torch.sigmoid(self.dispconv[i](x.float()))


class DepthNet(nn.Module):
    """Monocular depth network.

    Input: (B, 3, H, W) uint8 or float in [0, 1] (normalised inside), H and W multiples of 32 and
    at least 64.
    ``.train()``: a list of ``cfg.num_scales`` depths, full resolution first: (B, 1, H, W),
    (B, 1, H/2, W/2), ... ``.eval()``: one full-resolution depth (B, 1, H, W).
    Depth lies in [cfg.min_depth, cfg.max_depth] (network units; scale-consistent, not metric).
    """

    def __init__(self, cfg: ModelConfig | None = None):
        super().__init__()
        self.cfg = cfg = ModelConfig() if cfg is None else cfg
        if not 0 < cfg.min_depth < cfg.max_depth:
            raise ValueError(f"need 0 < min_depth < max_depth, got {cfg.min_depth!r}, {cfg.max_depth!r}")
        self.normalize = ImageNormalizer(1)
        self.encoder = ResNetEncoder(cfg.num_layers, num_input_images=1)
        self.decoder = DepthDecoder(self.encoder.num_ch_enc, cfg.num_scales)
        self.disp_a = 1.0 / cfg.min_depth - 1.0 / cfg.max_depth
        self.disp_b = 1.0 / cfg.max_depth

    def disparity_to_depth(self, x: torch.Tensor) -> torch.Tensor:
        """Sigmoid output x in [0, 1] -> depth 1 / (a x + b) in [min_depth, max_depth]."""
        return 1.0 / (self.disp_a * x + self.disp_b)

    def depth_to_disparity(self, depth: torch.Tensor) -> torch.Tensor:
        """Inverse of ``disparity_to_depth``."""
        return (1.0 / depth - self.disp_b) / self.disp_a

    def encode(self, image: torch.Tensor) -> list[torch.Tensor]:
        """Encoder feature maps (5 of them, 1/2 ... 1/32 resolution) of a checked, normalised image."""
        if not _graph_capture():
            check_image(image, "image", min_size=MIN_SIZE)
        return self.encoder(self.normalize(image))

    @staticmethod
    def global_descriptor(features: list[torch.Tensor]) -> torch.Tensor:
        """(B, 512) L2-normalised image descriptor: the last encoder map, average-pooled (float32)."""
        return F.normalize(features[-1].float().mean(dim=(2, 3)), dim=1)

    def depth_and_descriptor(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Inference: full-resolution depth (B, 1, H, W) and ``global_descriptor`` from one encoder pass."""
        feats = self.encode(image)
        depth = self.disparity_to_depth(self.decoder(feats, all_scales=False)[0].float())
        return depth, self.global_descriptor(feats)

    def forward(self, image: torch.Tensor) -> torch.Tensor | list[torch.Tensor]:
        sigmoids = self.decoder(self.encode(image), all_scales=self.training)
        depths = [self.disparity_to_depth(x) for x in sigmoids]
        return depths if self.training else depths[0]

    def load_imagenet_encoder(self, path: str | os.PathLike) -> None:
        """Initialise the encoder from a local torchvision-format ImageNet ResNet state dict."""
        load_imagenet_weights(self.encoder, path)
