"""ResNet-18/34 encoder with torchvision's parameter names, written here because torchvision does not
import beside this torch.

Parameter names are torchvision's (``conv1``, ``bn1``, ``layer1.0.conv1``, ``layer2.0.downsample.0``,
...), so a torchvision ImageNet state dict (``resnet18-f37072fd.pth``) loads by key name with
``load_imagenet_weights``. The classifier (``fc``) is not part of the encoder; its keys in such a file
are ignored.

``ResNetEncoder.forward`` returns the five feature maps a U-Net decoder needs (Monodepth2 / SC-Depth
layout): after ``relu(bn1(conv1))`` (64 ch, 1/2), ``layer1`` (64, 1/4), ``layer2`` (128, 1/8),
``layer3`` (256, 1/16) and ``layer4`` (512, 1/32). It expects already-normalised input; DepthNet and
PoseNet normalise inside.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from torch import nn

from depth.errors import WeightsError

BLOCKS_PER_LAYER = {18: (2, 2, 2, 2), 34: (3, 4, 6, 3)}
NUM_CH_ENC = (64, 64, 128, 256, 512)


class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, in_ch: int, out_ch: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, out_ch, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_ch)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(out_ch, out_ch, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_ch)
        self.downsample = None
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_ch, out_ch, 1, stride, bias=False), nn.BatchNorm2d(out_ch)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNetEncoder(nn.Module):
    """ResNet-18/34 trunk taking ``3 * num_input_images`` channels (PoseNet stacks two frames)."""

    def __init__(self, num_layers: int = 18, num_input_images: int = 1):
        super().__init__()
        if num_layers not in BLOCKS_PER_LAYER:
            raise ValueError(f"num_layers must be one of {sorted(BLOCKS_PER_LAYER)}, got {num_layers!r}")
        if num_input_images < 1:
            raise ValueError(f"num_input_images must be >= 1, got {num_input_images!r}")
        self.num_layers = num_layers
        self.num_input_images = num_input_images
        self.num_ch_enc = NUM_CH_ENC
        self.conv1 = nn.Conv2d(3 * num_input_images, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        blocks = BLOCKS_PER_LAYER[num_layers]
        in_ch = 64
        for i, (n, out_ch) in enumerate(zip(blocks, NUM_CH_ENC[1:])):
            stride = 1 if i == 0 else 2
            layer = [BasicBlock(in_ch, out_ch, stride)] + [BasicBlock(out_ch, out_ch) for _ in range(n - 1)]
            setattr(self, f"layer{i + 1}", nn.Sequential(*layer))
            in_ch = out_ch
        # torchvision's initialisation, so random init trains like the reference implementations
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        f0 = self.relu(self.bn1(self.conv1(x)))
        f1 = self.layer1(self.maxpool(f0))
        f2 = self.layer2(f1)
        f3 = self.layer3(f2)
        f4 = self.layer4(f3)
        return [f0, f1, f2, f3, f4]


def _read_state_dict(path: Path) -> dict[str, torch.Tensor]:
    if not path.is_file():
        raise WeightsError(f"{path}: pretrained weights file not found")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated zip, foreign pickle, ...: the loader's own types vary
        raise WeightsError(f"{path}: cannot read as a PyTorch state dict ({type(exc).__name__}: {exc})") from None
    if isinstance(data, dict) and "state_dict" in data and isinstance(data["state_dict"], dict):
        data = data["state_dict"]  # some tools wrap the weights
    if not isinstance(data, dict) or not all(isinstance(v, torch.Tensor) for v in data.values()):
        raise WeightsError(f"{path}: expected a mapping of parameter names to tensors")
    return data


def load_imagenet_weights(
    encoder: ResNetEncoder, path: str | os.PathLike, num_input_images: int | None = None
) -> None:
    """Load a torchvision-format ResNet state dict into ``encoder`` by key name, in place.

    For ``num_input_images`` > 1 (PoseNet: 2) the RGB filters of ``conv1`` are repeated for every
    stacked frame and divided by the number of frames, so a pair of identical frames gives the
    ImageNet response (Monodepth2's rule). ``fc.*`` keys are ignored. Anything else missing,
    unexpected or of the wrong shape raises ``WeightsError`` listing the keys.
    """
    path = Path(path)
    n = encoder.num_input_images if num_input_images is None else num_input_images
    if n != encoder.num_input_images:
        raise ValueError(
            f"num_input_images={n} but the encoder takes {encoder.num_input_images} image(s) "
            f"({3 * encoder.num_input_images} channels)"
        )
    loaded = {k: v for k, v in _read_state_dict(path).items() if not k.startswith("fc.")}
    if "conv1.weight" in loaded and n > 1 and loaded["conv1.weight"].shape[1] == 3:
        loaded["conv1.weight"] = torch.cat([loaded["conv1.weight"]] * n, dim=1) / n
    own = encoder.state_dict()
    missing = sorted(set(own) - set(loaded))
    unexpected = sorted(set(loaded) - set(own))
    mismatched = [
        f"{k} (file {tuple(loaded[k].shape)}, encoder {tuple(own[k].shape)})"
        for k in sorted(set(own) & set(loaded))
        if loaded[k].shape != own[k].shape
    ]
    if missing or unexpected or mismatched:
        parts = [f"{path}: does not fit a ResNet-{encoder.num_layers} encoder"]
        if missing:
            parts.append(f"missing keys: {', '.join(missing)}")
        if unexpected:
            parts.append(f"unexpected keys: {', '.join(unexpected)}")
        if mismatched:
            parts.append(f"shape mismatch: {', '.join(mismatched)}")
        raise WeightsError("; ".join(parts))
    encoder.load_state_dict(loaded, strict=True)
