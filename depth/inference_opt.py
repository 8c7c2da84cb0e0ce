"""Inference-only rewrites of the networks: conv+BN fusion and channels-last memory format.

Both keep the outputs (to float rounding; pinned by tests/depth/test_inference_opt.py) and return a
*new* module, leaving the training model untouched. Measured effect: benches/bench_depth.py.
"""

from __future__ import annotations

import copy

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from depth.resnet import BasicBlock, ResNetEncoder


def _fuse_pair(parent: nn.Module, conv_name: str, bn_name: str) -> None:
    conv, bn = getattr(parent, conv_name), getattr(parent, bn_name)
    setattr(parent, conv_name, fuse_conv_bn_eval(conv, bn))
    setattr(parent, bn_name, nn.Identity())


def fuse_conv_bn(model: nn.Module) -> nn.Module:
    """A copy of ``model`` in eval mode with every ResNet conv+BatchNorm pair folded into one conv."""
    model = copy.deepcopy(model).eval()
    for m in model.modules():
        if isinstance(m, ResNetEncoder):
            _fuse_pair(m, "conv1", "bn1")
        elif isinstance(m, BasicBlock):
            _fuse_pair(m, "conv1", "bn1")
            _fuse_pair(m, "conv2", "bn2")
            if m.downsample is not None:
                m.downsample = nn.Sequential(fuse_conv_bn_eval(m.downsample[0], m.downsample[1]))
    leftover = [n for n, m in model.named_modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    if leftover:  # a new layer type was added without teaching this function about it
        raise RuntimeError(f"fuse_conv_bn left BatchNorm layers unfused: {', '.join(leftover)}")
    return model


def to_channels_last(model: nn.Module) -> nn.Module:
    """``model`` with 4-D weights in channels-last layout (oneDNN's native layout on CPU; inputs are
    converted by the caller with ``x.contiguous(memory_format=torch.channels_last)``)."""
    return model.to(memory_format=torch.channels_last)


def optimize_for_inference(model: nn.Module) -> nn.Module:
    """The fastest eager rewrite measured on CPU: fused conv+BN, channels-last. A new module."""
    return to_channels_last(fuse_conv_bn(model))
