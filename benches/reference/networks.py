"""sc_depth_pl's DepthNet and PoseNet, plain: torchvision-style ResNet-18 (NCHW, BatchNorm kept
separate), Monodepth2's DepthDecoder (ReflectionPad2d + Conv2d + ELU blocks, nearest upsampling,
sigmoid heads), the four-convolution PoseDecoder with 0.01 output scaling. Same architecture and
parameter count as ``depth.DepthNet`` / ``depth.PoseNet``; ``load_scvo_weights`` copies scvo's weights
in, so both compute the same function."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


class BasicBlock(nn.Module):
    def __init__(self, inplanes, planes, stride=1):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = None
        if stride != 1 or inplanes != planes:
            self.downsample = nn.Sequential(nn.Conv2d(inplanes, planes, 1, stride, bias=False), nn.BatchNorm2d(planes))

    def forward(self, x):
        identity = x
        out = self.conv1(x)
        out = self.bn1(out)
        out = self.relu(out)
        out = self.conv2(out)
        out = self.bn2(out)
        if self.downsample is not None:
            identity = self.downsample(x)
        out = out + identity
        return self.relu(out)


class ResnetEncoder(nn.Module):
    """ResNet-18 trunk with ``3 * num_input_images`` input channels; five feature maps."""

    def __init__(self, num_input_images=1):
        super().__init__()
        self.num_ch_enc = [64, 64, 128, 256, 512]
        self.conv1 = nn.Conv2d(3 * num_input_images, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        layers, inplanes = [], 64
        for i, planes in enumerate([64, 128, 256, 512]):
            stride = 1 if i == 0 else 2
            layers.append(nn.Sequential(BasicBlock(inplanes, planes, stride), BasicBlock(planes, planes)))
            inplanes = planes
        self.layer1, self.layer2, self.layer3, self.layer4 = layers
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def forward(self, x):
        features = []
        x = self.conv1(x)
        x = self.bn1(x)
        features.append(self.relu(x))
        features.append(self.layer1(self.maxpool(features[-1])))
        features.append(self.layer2(features[-1]))
        features.append(self.layer3(features[-1]))
        features.append(self.layer4(features[-1]))
        return features


class Conv3x3(nn.Module):
    def __init__(self, in_channels, out_channels):
        super().__init__()
        self.pad = nn.ReflectionPad2d(1)
        self.conv = nn.Conv2d(in_channels, out_channels, 3)

    def forward(self, x):
        return self.conv(self.pad(x))


class ConvBlock(nn.Module):
    def __init__(self, in_channels, out_channels):
        super().__init__()
        self.conv = Conv3x3(in_channels, out_channels)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x):
        return self.nonlin(self.conv(x))


class DepthDecoder(nn.Module):
    def __init__(self, num_ch_enc, scales=range(4)):
        super().__init__()
        self.scales = list(scales)
        self.num_ch_enc = num_ch_enc
        self.num_ch_dec = [16, 32, 64, 128, 256]
        self.upconv0, self.upconv1 = nn.ModuleList(), nn.ModuleList()
        for i in range(5):
            ch_in = self.num_ch_enc[-1] if i == 4 else self.num_ch_dec[i + 1]
            self.upconv0.append(ConvBlock(ch_in, self.num_ch_dec[i]))
            ch_in = self.num_ch_dec[i] + (self.num_ch_enc[i - 1] if i > 0 else 0)
            self.upconv1.append(ConvBlock(ch_in, self.num_ch_dec[i]))
        self.dispconv = nn.ModuleList(Conv3x3(self.num_ch_dec[s], 1) for s in self.scales)

    def forward(self, input_features):
        outputs = {}
        x = input_features[-1]
        for i in range(4, -1, -1):
            x = self.upconv0[i](x)
            x = [F.interpolate(x, scale_factor=2, mode="nearest")]
            if i > 0:
                x += [input_features[i - 1]]
            x = torch.cat(x, 1)
            x = self.upconv1[i](x)
            if i in self.scales:
                outputs[i] = torch.sigmoid(self.dispconv[i](x))
        return outputs


class RefDepthNet(nn.Module):
    """ImageNet-normalise, encode, decode; depth = 1 / (a x + b) in [0.1, 100]; a list of depths,
    finest first, in train mode, the full-resolution depth in eval mode."""

    def __init__(self, num_scales=4, min_depth=0.1, max_depth=100.0):
        super().__init__()
        self.encoder = ResnetEncoder(1)
        self.decoder = DepthDecoder(self.encoder.num_ch_enc, range(num_scales))
        self.num_scales = num_scales
        self.a, self.b = 1.0 / min_depth - 1.0 / max_depth, 1.0 / max_depth
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, x):
        x = (x - self.mean) / self.std
        outputs = self.decoder(self.encoder(x))
        depths = [1.0 / (self.a * outputs[s] + self.b) for s in range(self.num_scales)]
        return depths if self.training else depths[0]


class PoseDecoder(nn.Module):
    def __init__(self, num_ch_enc):
        super().__init__()
        self.squeeze = nn.Conv2d(num_ch_enc[-1], 256, 1)
        self.pose_0 = nn.Conv2d(256, 256, 3, 1, 1)
        self.pose_1 = nn.Conv2d(256, 256, 3, 1, 1)
        self.pose_2 = nn.Conv2d(256, 6, 1)
        self.relu = nn.ReLU()

    def forward(self, input_features):
        out = self.relu(self.squeeze(input_features[-1]))
        out = self.relu(self.pose_0(out))
        out = self.relu(self.pose_1(out))
        out = self.pose_2(out)
        out = out.mean(3).mean(2)
        return 0.01 * out.view(-1, 6)


class RefPoseNet(nn.Module):
    def __init__(self):
        super().__init__()
        self.encoder = ResnetEncoder(2)
        self.decoder = PoseDecoder(self.encoder.num_ch_enc)
        self.register_buffer("mean", torch.tensor(MEAN * 2).view(1, 6, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(STD * 2).view(1, 6, 1, 1), persistent=False)

    def forward(self, img1, img2):
        x = torch.cat([img1, img2], 1)
        x = (x - self.mean) / self.std
        return self.decoder(self.encoder(x))


_POSE_KEYS = {"decoder.conv1.": "decoder.pose_0.", "decoder.conv2.": "decoder.pose_1.", "decoder.out.": "decoder.pose_2."}


def _map_key(key: str) -> str:
    """scvo parameter name -> the reference's."""
    for a, b in _POSE_KEYS.items():
        if key.startswith(a):
            return b + key[len(a):]
    if key.startswith(("decoder.upconv0.", "decoder.upconv1.")):  # scvo: Sequential(Conv2d(reflect), ELU)
        head, idx, _, leaf = key.rsplit(".", 3)
        return f"{head}.{idx}.conv.conv.{leaf}"
    if key.startswith("decoder.dispconv."):
        head, idx, leaf = key.rsplit(".", 2)
        return f"{head}.{idx}.conv.{leaf}"
    return key


def load_scvo_weights(ref: nn.Module, scvo_net: nn.Module) -> nn.Module:
    """Copy a ``depth.DepthNet`` / ``depth.PoseNet``'s weights (and BN statistics) into ``ref``."""
    mapped = {_map_key(k): v for k, v in scvo_net.state_dict().items()}
    ref.load_state_dict(mapped, strict=True)
    return ref
