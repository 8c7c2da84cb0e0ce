"""Inference-only rewrites of the networks: conv+BN fusion, DepthNet's decoder without its upsampled
maps (``depth.subpixel_decoder``) and channels-last memory format, and (opt-in) Inductor compilation
with freezing on top of them.

All keep the outputs (to float rounding; pinned by tests/depth/test_inference_opt.py) and work on a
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
    """The fastest eager rewrite measured on CPU: fused conv+BN, a DepthNet's decoder as a
    ``SubpixelDecoder``, channels-last. A new module."""
    from depth.depth_net import DepthDecoder
    from depth.subpixel_decoder import SubpixelDecoder

    model = fuse_conv_bn(model)
    for m in model.modules():
        if isinstance(getattr(m, "decoder", None), DepthDecoder):
            m.decoder = SubpixelDecoder(m.decoder)
    return to_channels_last(model)


class _DepthAndDescriptor(nn.Module):
    """``DepthNet.depth_and_descriptor`` as a module's forward, so torch.compile sees one graph."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, image: torch.Tensor):
        return self.net.depth_and_descriptor(image)


class CompiledInference:
    """An inference module compiled with torch.compile (Inductor, with *freezing*: weights become
    constants, so oneDNN prepacks them and fuses the pointwise ops around each convolution).

    Measured (benches/bench_depth.py, 320x256, batch 1, 2 threads, OMP_WAIT_POLICY=PASSIVE, a loaded
    AVX2 machine): DepthNet + PoseNet 0.74x the plain reference's CPU time (0.90x wall), against 0.86x
    (0.87x wall) for the eager fused channels-last default: a modest gain, not a large one. The cost
    is the compilation on the first call of every new input shape (and dtype): 110 s for DepthNet and
    30 s for PoseNet there; Inductor caches compiled kernels on disk between runs. Needs a C++
    compiler. Call it like the module; ``depth_and_descriptor`` for a DepthNet."""

    def __init__(self, model: nn.Module):
        from depth.depth_net import DepthNet

        self.module = model
        self._forward = torch.compile(model, dynamic=False)
        self._dd = torch.compile(_DepthAndDescriptor(model), dynamic=False) if isinstance(model, DepthNet) else None

    @staticmethod
    def _frozen(fn, *args):
        import torch._inductor.config as inductor_config

        with inductor_config.patch(freezing=True):
            return fn(*args)

    def __call__(self, *args):
        return self._frozen(self._forward, *args)

    def depth_and_descriptor(self, image: torch.Tensor):
        if self._dd is None:
            raise AttributeError("depth_and_descriptor: this compiled module is not a DepthNet")
        return self._frozen(self._dd, image)

    def encode(self, image: torch.Tensor):  # descriptor-only calls stay eager (rare; not worth a graph)
        return self.module.encode(image)


def compile_for_inference(model: nn.Module) -> CompiledInference:
    """``model`` (already ``optimize_for_inference``-d, or it is done here: a copy) compiled with
    Inductor freezing; see ``CompiledInference``. Feed it channels-last inputs, in inference mode."""
    fused = not any(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in model.modules())
    return CompiledInference(model.eval() if fused else optimize_for_inference(model))
