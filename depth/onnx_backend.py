"""ONNX Runtime backend for DepthPredictor (``backend="onnxruntime"``): the networks exported on the
fly to a temporary folder and run as onnxruntime CPU sessions.

The depth graph returns depth and the global descriptor from one encoder pass (outputs ``depth``,
``descriptor``); the pose graph is the one ``scvo export`` writes. Exporting costs a few seconds
when the predictor is built; the files are deleted once the sessions hold the models.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import torch
from torch import nn

from depth.depth_net import DepthNet
from depth.export import _export_onnx, _require
from depth.pose_net import PoseNet


class _DepthAndDescriptor(nn.Module):
    def __init__(self, net: DepthNet):
        super().__init__()
        self.net = net

    def forward(self, image: torch.Tensor):
        return self.net.depth_and_descriptor(image)


class OnnxRuntimeNets:
    """``depth(x) -> (depth, descriptor)`` and ``pose(tgt, ref) -> (B, 6)`` on onnxruntime sessions."""

    def __init__(self, depth_net: DepthNet, pose_net: PoseNet | None, threads: int | None = None):
        ort = _require("onnxruntime")
        so = ort.SessionOptions()
        so.intra_op_num_threads = int(threads or torch.get_num_threads())
        so.inter_op_num_threads = 1
        cfg = depth_net.cfg
        gen = torch.Generator().manual_seed(0)
        x = torch.rand(1, 3, cfg.height, cfg.width, generator=gen)
        self.pose_session = None
        with tempfile.TemporaryDirectory(prefix="scvo-ort-") as tmp, torch.inference_mode():
            path = Path(tmp) / "depth.onnx"
            _export_onnx(_DepthAndDescriptor(depth_net.eval()), (x,), path, ["image"], ["depth", "descriptor"], cfg)
            self.depth_session = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
            if pose_net is not None:
                path = Path(tmp) / "pose.onnx"
                _export_onnx(pose_net.eval(), (x, x), path, ["img_tgt", "img_ref"], ["pose"], cfg)
                self.pose_session = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])

    @staticmethod
    def _np(x: torch.Tensor):
        return x.detach().to("cpu", torch.float32).contiguous().numpy()

    def depth(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        depth, desc = self.depth_session.run(None, {"image": self._np(x)})
        return torch.from_numpy(depth), torch.from_numpy(desc)

    def pose(self, img_tgt: torch.Tensor, img_ref: torch.Tensor) -> torch.Tensor:
        (vec,) = self.pose_session.run(None, {"img_tgt": self._np(img_tgt), "img_ref": self._np(img_ref)})
        return torch.from_numpy(vec)
