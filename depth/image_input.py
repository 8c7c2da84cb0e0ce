"""Network input handling shared by DepthNet and PoseNet: checks and ImageNet normalisation.

Users pass images as uint8 (0..255) or float in [0, 1], shape (B, 3, H, W); the networks convert and
normalise with the ImageNet mean/std (buffers, so they travel with ``.to(device)`` and into exports).
"""

from __future__ import annotations

import math

import torch
from torch import nn

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# Float inputs may overshoot [0, 1] by rounding (resizing, colour jitter) but not by a 0..255 mistake.
RANGE_TOLERANCE = 1e-3


def _graph_capture() -> bool:
    """True while tracing/exporting/compiling: data-dependent checks must stay out of the graph."""
    if torch.jit.is_tracing() or torch.jit.is_scripting():
        return True
    compiler = getattr(torch, "compiler", None)
    if compiler is not None:
        if compiler.is_compiling() or (hasattr(compiler, "is_exporting") and compiler.is_exporting()):
            return True
    return bool(torch.onnx.is_in_onnx_export())


def check_image(image: torch.Tensor, name: str = "image", multiple_of: int = 32, min_size: int = 32) -> None:
    """Raise ValueError naming ``name`` unless ``image`` is a finite (B, 3, H, W) uint8 or [0, 1] float
    tensor with H and W multiples of ``multiple_of`` (the encoder downsamples 32x) and >= min_size."""
    if not isinstance(image, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor (B, 3, H, W), got {type(image).__name__}")
    if image.dim() != 4 or image.shape[1] != 3:
        raise ValueError(f"{name} must have shape (B, 3, H, W), got {tuple(image.shape)}")
    b, _, h, w = image.shape
    if b == 0 or h == 0 or w == 0:
        raise ValueError(f"{name} is empty: shape {tuple(image.shape)}")
    if h % multiple_of or w % multiple_of:
        raise ValueError(
            f"{name} height and width must be multiples of {multiple_of}, got {h}x{w} (H x W); "
            "resize first (depth.DepthPredictor does it for you)"
        )
    if h < min_size or w < min_size:
        raise ValueError(f"{name} must be at least {min_size}x{min_size}, got {h}x{w} (H x W)")
    if image.dtype == torch.uint8:
        return
    if not image.is_floating_point():
        raise ValueError(f"{name} must be uint8 or floating point, got {image.dtype}")
    lo, hi = torch.aminmax(image.detach())  # one pass; NaN propagates, Inf shows as a bound
    lo, hi = float(lo), float(hi)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"{name} contains NaN or Inf values")
    if lo < -RANGE_TOLERANCE or hi > 1 + RANGE_TOLERANCE:
        raise ValueError(
            f"{name} float values must lie in [0, 1], got [{lo:.4g}, {hi:.4g}] "
            "(pass uint8 for 0..255 images)"
        )


class ImageNormalizer(nn.Module):
    """uint8 or [0, 1] float (B, 3k, H, W) -> ImageNet-normalised float, per stacked RGB triple."""

    def __init__(self, num_images: int = 1):
        super().__init__()
        mean = torch.tensor(IMAGENET_MEAN * num_images).view(1, -1, 1, 1)
        std = torch.tensor(IMAGENET_STD * num_images).view(1, -1, 1, 1)
        # Not persistent: constants, so checkpoints and torchvision keys stay free of them.
        self.register_buffer("mean", mean, persistent=False)
        self.register_buffer("inv_std", 1.0 / std, persistent=False)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        if image.dtype == torch.uint8:
            image = image.to(self.mean.dtype) / 255.0
        return (image - self.mean) * self.inv_std
