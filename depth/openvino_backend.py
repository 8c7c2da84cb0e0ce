"""OpenVINO backend for DepthPredictor (``backend="openvino"``): the networks exported to ONNX on the
fly, read by OpenVINO's CPU plugin and, for ``precision="int8"``, quantised after training by NNCF
with calibration frames the caller gives (frames of the sequence at hand).

What int8 covers, and why (measured with the shipped model on 7-Scenes frames 400-499, calibrated on
20 frames of 0-199, at its 160x128 or, for the whole-network and decoder-level figures, 320x256;
``benches/bench_depth.py`` for the speed):
- DepthNet: every convolution that reads an encoder feature map (ReLU outputs): the ResNet
  encoder, the decoder's skip convolutions (``depth.subpixel_decoder``) and its first 1/32
  convolution: depth 0.07 % from float32 (0.09 % at most per frame). Everything that reads the
  decoder's ELU maps stays float32: depth is 1 / (a x + b) of a sigmoid x that sits near 0 for most
  pixels, so a small absolute error in the last logits is a large relative error in depth. The whole
  network in int8 moved depth by 50-67 % (a global scale, log-depth correlation 0.98), the decoder's
  other first convolutions in int8 too by 15 %, the encoder and the decoder's coarsest level by 0.9 %.
- PoseNet: the encoder without its first convolution (the 6-channel 7x7 on the normalised image
  pair) and without its last stage (layer4, 512 channels at 1/32 resolution, where int8 saved
  little time): translation 1.8-2.6 % of the step from float32, rotation 0.05 deg on average (pairs
  4 and 12 frames apart). With both in int8 as well: 6-11 % and 0.12-0.29 deg; the pose decoder
  (tiny, at 1/32 resolution) stays float32.
The ONNX files live in a temporary folder only while OpenVINO reads them.

OpenVINO's CPU plugin swaps the calling thread's alternate signal stack and, when two of its plugins
are released out of order, leaves a freed buffer there; Python's signal handlers then write into
freed memory (a segmentation fault later, in unrelated code). Building and closing run inside
``depth.signal_stack.keep_signal_stack``, which puts the thread's stack back.
"""

from __future__ import annotations

import contextlib
import io
import logging
import tempfile
from pathlib import Path

import numpy as np
import torch

from depth.depth_net import NUM_CH_DEC, DepthNet
from depth.export import ExportError, _export_onnx
from depth.inference_opt import fuse_conv_bn
from depth.subpixel_decoder import subpixel_decoder
from depth.onnx_backend import _DepthAndDescriptor
from depth.pose_net import PoseNet
from depth.signal_stack import keep_signal_stack

OV_PRECISIONS = ("float32", "int8")
# NNCF ignored scopes (regular expressions on the ONNX node names). DepthNet: every node but the
# encoder, the decoder's skip convolutions and its first (1/32) convolution; PoseNet: every node
# outside the encoder, and the encoder's first convolution and last stage.
_DEPTH_FLOAT_NODES = [rf"^(?!/encoder/|/decoder/up\.\d+/skip/|/decoder/upconv0\.{len(NUM_CH_DEC) - 1}/).*"]
_POSE_FLOAT_NODES = [r"^(?!/encoder/).*", r"^/encoder/conv1/.*", r"^/encoder/layer4/.*"]
MIN_CALIBRATION_FRAMES = 2


def _require_openvino():
    try:
        import openvino
    except ModuleNotFoundError:
        raise ExportError("backend='openvino' needs the optional package 'openvino': "
                          "pip install 'scvo[openvino]'") from None
    return openvino


def _require_nncf():
    try:
        import nncf
    except ModuleNotFoundError:
        raise ExportError("precision='int8' with backend='openvino' needs the optional package 'nncf': "
                          "pip install 'scvo[openvino]'") from None
    logging.getLogger("nncf").setLevel(logging.ERROR)  # its per-op INFO lines and progress bars
    return nncf


def _silently(fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` with stdout / stderr captured: NNCF draws its own progress bars (rich),
    which no logger level turns off and which would break through ``--quiet``."""
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return fn(*args, **kwargs)


def check_calibration(frames: torch.Tensor | None, height: int, width: int) -> np.ndarray:
    """Calibration frames -> (N, 3, H, W) float32 numpy at model resolution, or a ValueError."""
    if frames is None:
        raise ValueError("precision='int8' needs calibration frames (calibration=...: a few frames of the "
                         "sequence to run, uint8 (N, H, W, 3)); none were given")
    arr = frames.detach().to("cpu", torch.float32).contiguous().numpy() if isinstance(frames, torch.Tensor) \
        else np.asarray(frames, dtype=np.float32)
    if arr.ndim != 4 or arr.shape[1:] != (3, height, width):
        raise ValueError(f"calibration frames must be (N, 3, {height}, {width}) at model resolution, got {arr.shape}")
    if arr.shape[0] < MIN_CALIBRATION_FRAMES:
        raise ValueError(f"precision='int8' needs at least {MIN_CALIBRATION_FRAMES} calibration frames, "
                         f"got {arr.shape[0]}")
    return np.ascontiguousarray(arr)


class OpenVinoNets:
    """``depth(x) -> (depth, descriptor)`` and ``pose(tgt, ref) -> (B, 6)`` on OpenVINO CPU models.

    ``precision``: 'float32' (outputs equal to torch to ~1e-6) or 'int8' (see the module docstring;
    ``calibration``: (N, 3, H, W) frames in [0, 1] at the model's resolution, N >= 2; PoseNet is
    calibrated on consecutive pairs of them). Compiled for latency with ``threads`` CPU threads.
    """

    def __init__(self, depth_net: DepthNet, pose_net: PoseNet | None, threads: int | None = None,
                 precision: str = "float32", calibration: torch.Tensor | None = None):
        if precision not in OV_PRECISIONS:
            raise ValueError(f"backend='openvino' precision must be one of {', '.join(OV_PRECISIONS)}, got {precision!r}")
        ov = _require_openvino()
        cfg = depth_net.cfg
        cal = check_calibration(calibration, cfg.height, cfg.width) if precision == "int8" else None
        nncf = _require_nncf() if precision == "int8" else None
        self.precision = precision
        self._core, self._compiled, self._depth, self._pose = None, [], None, None  # what close() releases
        # OpenVINO's CPU plugin swaps this thread's alternate signal stack (depth.signal_stack)
        with keep_signal_stack():
            self._build(ov, nncf, depth_net, pose_net, cfg, cal, threads)

    def _build(self, ov, nncf, depth_net, pose_net, cfg, cal, threads) -> None:
        # the core, the compiled models and their requests are kept, to be released in the reverse
        # order of their making (close), not in whatever order the garbage collector picks
        self._core = core = ov.Core()
        config = {"PERFORMANCE_HINT": "LATENCY", "INFERENCE_NUM_THREADS": int(threads or torch.get_num_threads())}
        x = torch.from_numpy(cal[:1]) if cal is not None else \
            torch.rand(1, 3, cfg.height, cfg.width, generator=torch.Generator().manual_seed(0))
        with tempfile.TemporaryDirectory(prefix="scvo-ov-") as tmp, torch.inference_mode():
            path = Path(tmp) / "depth.onnx"
            # the decoder without its upsampled maps (depth.subpixel_decoder): exact, 7 ms less here
            net = subpixel_decoder(fuse_conv_bn(depth_net))
            _export_onnx(_DepthAndDescriptor(net), (x,), path, ["image"], ["depth", "descriptor"], cfg)
            model = core.read_model(str(path))
            if nncf is not None:
                model = _silently(nncf.quantize, model, nncf.Dataset([f[None] for f in cal]), subset_size=len(cal),
                                  ignored_scope=nncf.IgnoredScope(patterns=_DEPTH_FLOAT_NODES, validate=False))
            self._compiled.append(core.compile_model(model, "CPU", config))
            self._depth = self._compiled[-1].create_infer_request()
            if pose_net is not None:
                path = Path(tmp) / "pose.onnx"
                _export_onnx(pose_net.eval(), (x, x), path, ["img_tgt", "img_ref"], ["pose"], cfg)
                model = core.read_model(str(path))
                if nncf is not None:  # on consecutive pairs of the calibration frames
                    pairs = [{"img_tgt": a[None], "img_ref": b[None]} for a, b in zip(cal[1:], cal[:-1])]
                    model = _silently(nncf.quantize, model, nncf.Dataset(pairs), subset_size=len(pairs),
                                      ignored_scope=nncf.IgnoredScope(patterns=_POSE_FLOAT_NODES, validate=False))
                self._compiled.append(core.compile_model(model, "CPU", config))
                self._pose = self._compiled[-1].create_infer_request()

    def close(self) -> None:
        """Releases the requests, then the compiled models, then the core (idempotent)."""
        with keep_signal_stack():  # a compiled model's destruction sets the signal stack it saved
            for name in ("_pose", "_depth"):
                if getattr(self, name, None) is not None:
                    setattr(self, name, None)
            while getattr(self, "_compiled", None):
                self._compiled.pop()
            self._core = None

    def __del__(self):
        self.close()

    @staticmethod
    def _np(x: torch.Tensor) -> np.ndarray:
        return x.detach().to("cpu", torch.float32).contiguous().numpy()

    def depth(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self._depth.infer({"image": self._np(x)})
        # the request reuses its output buffers: copy before the next call
        return (torch.from_numpy(np.array(out["depth"])), torch.from_numpy(np.array(out["descriptor"])))

    def pose(self, img_tgt: torch.Tensor, img_ref: torch.Tensor) -> torch.Tensor:
        if self._pose is None:
            raise ValueError("this predictor has no PoseNet")
        out = self._pose.infer({"img_tgt": self._np(img_tgt), "img_ref": self._np(img_ref)})
        return torch.from_numpy(np.array(out["pose"]))

