"""Inference API: depth, relative poses and a global descriptor for frames of any resolution.

``DepthPredictor`` wraps a checkpoint (or a DepthNet/PoseNet pair): it resizes frames to the model's
resolution, runs the networks batched under ``torch.inference_mode`` (on CPU, or CUDA when asked or
available), and returns depth at the requested resolution with the matching intrinsics.

Resizing: frames are resized (not cropped) to the model's W x H with antialiased bilinear
interpolation; the depth map comes back at ``out_size`` (default: the input size) by bilinear
interpolation of inverse depth (the network's native space, so a plane stays a plane). Both use the
pixel-centre convention of ``depth.geometry.scale_intrinsics``, which gives the returned K. When the
input's aspect ratio differs from the model's, the image is stretched: K stays exact (fx and fy scale
differently) but the network sees a distorted image, so train at the aspect you run at.
"""

from __future__ import annotations

import contextlib
import copy
import os
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from depth.checkpoint import Checkpoint, load_checkpoint
from depth.config import ModelConfig
from depth.depth_net import DepthNet
from depth.geometry import pose_vec_to_mat, scale_intrinsics
from depth.inference_opt import compile_for_inference, optimize_for_inference
from depth.pose_net import PoseNet

PRECISIONS = ("float32", "bfloat16", "float16", "int8")
BACKENDS = ("torch", "onnxruntime", "openvino")


@dataclass
class DepthPrediction:
    depth: np.ndarray  # (N, H, W) float32, network units, at out_size
    K: np.ndarray | None  # (3, 3) or (N, 3, 3) float64 intrinsics of `depth` (None when no K was given)
    descriptor: np.ndarray | None = None  # (N, D) float32, L2-normalised (when asked for)


def resolve_device(device: str | torch.device) -> torch.device:
    """'auto' -> CUDA when available, else CPU; anything else as torch.device."""
    if isinstance(device, str) and device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(device)
    except (RuntimeError, TypeError):  # torch.device("potato"): a usage error, not a bug
        raise ValueError(f"device={str(device)!r}: not a torch device (use cpu, cuda, cuda:N or auto)") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={str(device)!r} but CUDA is not available (use 'cpu' or 'auto')")
    return device


def _check_size(size, name: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in size)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be (width, height), got {size!r}") from None
    if w <= 0 or h <= 0:
        raise ValueError(f"{name} must be positive (width, height), got {size!r}")
    return w, h


class DepthPredictor:
    """Depth, pose and descriptors from a trained model.

    ``model``: a ``Checkpoint``, a checkpoint path, a ``(DepthNet, PoseNet)`` pair (PoseNet may be
    None), or a DepthNet alone. ``device``: 'cpu', 'cuda', 'cuda:N' or 'auto'. ``threads`` sets
    ``torch.set_num_threads`` (process-wide). ``optimize`` runs inference-only copies of the nets
    with conv+BN fused and channels-last layout (same outputs to 1e-5; measured faster on CPU, see
    benches/bench_depth.py). ``precision``: 'float32' (default, exact), or 'bfloat16' / 'float16'
    autocast (faster on CPUs with AMX/AVX512-BF16 and on GPUs; depth differs by ~0.3 % on average).
    ``batch_size`` bounds how many frames go through the network at once. ``backend``: 'torch'
    (default), 'onnxruntime' (CPU, float32; the nets are exported when the predictor is built,
    which takes seconds; needs ``pip install 'scvo[export]'``) or 'openvino' (CPU; needs ``pip
    install 'scvo[openvino]'``; ``depth.openvino_backend``): float32, or ``precision='int8'``, the
    convolutions that read encoder features quantised after training with ``calibration`` frames (a
    few frames of the sequence to run, in any form ``predict`` takes; quantising takes ~10 s):
    measured 0.39-0.40x the plain reference's time for DepthNet + PoseNet at 320x256 (0.42-0.45x
    end to end from 640x480 frames) with depth within 0.1 % of float32 (benches/bench_depth.py,
    tests/depth/test_openvino_backend.py). On shared cores set
    ``OMP_WAIT_POLICY=PASSIVE`` before torch is imported: spinning OpenMP threads made torch 3-8x
    slower under load, and with PASSIVE the torch default beat onnxruntime (benches/bench_depth.py).
    ``compile=True`` (torch backend, with ``optimize``) also compiles both networks with Inductor
    freezing (``depth.inference_opt.CompiledInference``): measured 0.74x the plain reference's CPU
    time against 0.86x for the eager default (DepthNet + PoseNet, 320x256, batch 1), outputs equal to
    1e-6, but the first call of each new input shape compiles for minutes (kernels are cached on
    disk between runs); only worth it for long sequences at a fixed batch size.
    The predictor runs its own copies of the networks: the caller's modules keep their mode and
    device.
    """

    def __init__(
        self,
        model: Checkpoint | str | os.PathLike | tuple | DepthNet,
        device: str | torch.device = "auto",
        threads: int | None = None,
        optimize: bool = True,
        precision: str = "float32",
        batch_size: int = 8,
        backend: str = "torch",
        compile: bool = False,
        calibration=None,
    ):
        if threads is not None:
            if int(threads) < 1:
                raise ValueError(f"threads must be >= 1, got {threads!r}")
            torch.set_num_threads(int(threads))
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
        if int(batch_size) < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size!r}")
        self.device = resolve_device(device)
        if precision == "float16" and self.device.type != "cuda":
            raise ValueError("precision='float16' needs a CUDA device; use 'bfloat16' on CPU")
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        if backend == "onnxruntime" and (self.device.type != "cpu" or precision != "float32"):
            raise ValueError("backend='onnxruntime' runs on device='cpu' in precision='float32'")
        if backend == "openvino" and (self.device.type != "cpu" or precision not in ("float32", "int8")):
            raise ValueError("backend='openvino' runs on device='cpu' in precision='float32' or 'int8'")
        if precision == "int8" and backend != "openvino":
            raise ValueError("precision='int8' needs backend='openvino'")
        if calibration is not None and precision != "int8":
            raise ValueError("calibration frames are for precision='int8' only")
        self.precision = precision
        self.batch_size = int(batch_size)
        self.optimize = bool(optimize) and backend == "torch"
        self.backend = backend
        if compile and not self.optimize:
            raise ValueError("compile=True needs backend='torch' and optimize=True")
        self.compile = bool(compile)

        if isinstance(model, (str, os.PathLike)):
            model = load_checkpoint(model)
        if isinstance(model, Checkpoint):
            if model.depth_net is None:
                raise ValueError(f"{model.path}: checkpoint was loaded with build=False; nothing to run")
            depth_net, pose_net = model.depth_net, model.pose_net
        elif isinstance(model, DepthNet):
            depth_net, pose_net = model, None
        elif isinstance(model, (tuple, list)) and len(model) == 2:
            depth_net, pose_net = model
        else:
            raise ValueError(f"model must be a Checkpoint, a path or (DepthNet, PoseNet), got {type(model).__name__}")
        if not isinstance(depth_net, DepthNet) or not (pose_net is None or isinstance(pose_net, PoseNet)):
            raise ValueError("model must hold a DepthNet and a PoseNet (or None)")
        self.model_config: ModelConfig = depth_net.cfg
        self.size = (int(self.model_config.width), int(self.model_config.height))  # (W, H)
        self._runtime = None
        self.has_pose = pose_net is not None
        if backend == "onnxruntime":
            from depth.onnx_backend import OnnxRuntimeNets

            self._runtime = OnnxRuntimeNets(depth_net, pose_net, threads)
            self.depth_net = self.pose_net = None
        elif backend == "openvino":
            from depth.openvino_backend import OpenVinoNets

            if calibration is not None:
                calibration = self._to_model_input(self._to_batch(calibration, "calibration"))
            self._runtime = OpenVinoNets(depth_net, pose_net, threads, precision, calibration)
            self.depth_net = self.pose_net = None
        else:
            self.depth_net = self._prepare(depth_net)
            self.pose_net = None if pose_net is None else self._prepare(pose_net)

    # --- setup --------------------------------------------------------------------------------

    def _prepare(self, net: torch.nn.Module) -> torch.nn.Module:
        # always a copy: the caller's model keeps its mode (train/eval) and device
        net = optimize_for_inference(net) if self.optimize else copy.deepcopy(net).eval()
        net = net.to(self.device)
        return compile_for_inference(net) if self.compile else net

    def _autocast(self):
        if self.precision == "float32":
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=getattr(torch, self.precision))

    # --- input handling -----------------------------------------------------------------------

    def _to_batch(self, images, name: str) -> torch.Tensor:
        """Frames -> (N, 3, H, W) float tensor in [0, 1] on the device, checked."""
        if isinstance(images, torch.Tensor):
            t = images.detach()
            if t.dim() == 3:
                t = t.unsqueeze(0)
            if t.dim() != 4 or t.shape[1] != 3:
                raise ValueError(f"{name}: a tensor must be (N, 3, H, W) or (3, H, W), got {tuple(images.shape)}")
        else:
            if isinstance(images, (list, tuple)):
                if len(images) == 0:
                    raise ValueError(f"{name} is an empty list")
                arrays = [np.asarray(a) for a in images]
                shapes = {a.shape for a in arrays}
                if len(shapes) > 1:
                    raise ValueError(f"{name}: frames of one call must share a shape, got {sorted(shapes)}")
                if arrays[0].ndim != 3:
                    raise ValueError(f"{name}: each frame must be (H, W, 3), got {arrays[0].shape}")
                arr = np.stack(arrays)
            else:
                arr = np.asarray(images)
                if arr.ndim == 3:
                    arr = arr[None]
            if arr.ndim != 4 or arr.shape[-1] != 3:
                raise ValueError(f"{name} must be (H, W, 3) or (N, H, W, 3) RGB, got shape {arr.shape}")
            if arr.dtype != np.uint8 and not np.issubdtype(arr.dtype, np.floating):
                raise ValueError(f"{name} must be uint8 or float in [0, 1], got dtype {arr.dtype}")
            arr = np.ascontiguousarray(arr)
            if any(st < 0 for st in arr.strides):  # a reversed length-1 axis counts as contiguous
                arr = arr.copy()
            t = torch.from_numpy(arr).permute(0, 3, 1, 2)
        if t.shape[0] == 0 or t.shape[2] == 0 or t.shape[3] == 0:
            raise ValueError(f"{name} is empty: shape {tuple(t.shape)} (N, 3, H, W)")
        if t.dtype == torch.uint8:
            t = t.to(self.device, non_blocking=True).float().div_(255.0)
        elif t.is_floating_point():
            t = t.to(self.device, dtype=torch.float32, non_blocking=True)
            lo, hi = (float(v) for v in torch.aminmax(t))
            if not (np.isfinite(lo) and np.isfinite(hi)):
                raise ValueError(f"{name} contains NaN or Inf values")
            if lo < -1e-3 or hi > 1 + 1e-3:
                raise ValueError(f"{name} float values must lie in [0, 1], got [{lo:.4g}, {hi:.4g}] (or pass uint8)")
        else:
            raise ValueError(f"{name} must be uint8 or float in [0, 1], got dtype {t.dtype}")
        return t

    def _to_model_input(self, x: torch.Tensor) -> torch.Tensor:
        w, h = self.size
        if x.shape[-2:] != (h, w):
            x = F.interpolate(x, size=(h, w), mode="bilinear", align_corners=False, antialias=True).clamp_(0.0, 1.0)
        if self.optimize:
            x = x.contiguous(memory_format=torch.channels_last)
        return x

    @staticmethod
    def _check_K(K, n: int) -> np.ndarray:
        Karr = np.asarray(K, dtype=np.float64)
        if Karr.shape not in ((3, 3), (n, 3, 3)):
            raise ValueError(f"K must be (3, 3) or ({n}, 3, 3) for {n} frame(s), got shape {Karr.shape}")
        if not np.isfinite(Karr).all():
            raise ValueError("K contains NaN or Inf values")
        return Karr

    # --- networks -----------------------------------------------------------------------------

    def _infer_depth(self, x: torch.Tensor, want_features: bool) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Model-resolution input (B, 3, h, w) -> (depth (B, 1, h, w) float32, pooled descriptor)."""
        if self._runtime is not None:
            depth, desc = self._runtime.depth(x)
            return depth, (desc if want_features else None)
        with self._autocast():
            depth, desc = self.depth_net.depth_and_descriptor(x)
        return depth, (desc if want_features else None)

    def _infer_pose(self, tgt: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        """Model-resolution pairs -> (B, 6) pose vectors (t, axis-angle) of T_ref_tgt."""
        if self._runtime is not None:
            return self._runtime.pose(tgt, ref)
        with self._autocast():
            return self.pose_net(tgt, ref)

    def _chunks(self, n: int):
        for start in range(0, n, self.batch_size):
            yield slice(start, min(n, start + self.batch_size))

    # --- public API ---------------------------------------------------------------------------

    @torch.inference_mode()
    def predict(self, images, K=None, out_size=None, descriptor: bool = False) -> DepthPrediction:
        """Depth of every frame (and optionally its descriptor, from the same encoder pass).

        ``images``: (H, W, 3) or (N, H, W, 3) uint8/float [0, 1] numpy, a list of (H, W, 3) frames,
        or a (N, 3, H, W) tensor. ``K``: (3, 3) or (N, 3, 3) intrinsics of the input frames, or None.
        ``out_size``: (W, H) of the returned depth, default the input size; 'model' for the model's.
        Returns depth (N, H_out, W_out) float32 (always with the N axis) and K for that resolution.
        """
        x = self._to_batch(images, "images")
        n, _, h_in, w_in = x.shape
        if out_size is None:
            w_out, h_out = w_in, h_in
        elif isinstance(out_size, str) and out_size == "model":
            w_out, h_out = self.size
        else:
            w_out, h_out = _check_size(out_size, "out_size")
        K_in = None if K is None else self._check_K(K, n)

        depths, descs = [], []
        for sl in self._chunks(n):
            depth, desc = self._infer_depth(self._to_model_input(x[sl]), descriptor)
            if depth.shape[-2:] != (h_out, w_out):
                # interpolate inverse depth: affine in pixels for a plane, so planes stay exact
                inv = F.interpolate(1.0 / depth, size=(h_out, w_out), mode="bilinear", align_corners=False)
                depth = 1.0 / inv
            depths.append(depth[:, 0].float().cpu())
            if desc is not None:
                descs.append(desc.cpu())
        depth_np = torch.cat(depths).numpy()
        K_out = None if K_in is None else scale_intrinsics(K_in, w_out / w_in, h_out / h_in)
        desc_np = torch.cat(descs).numpy() if descriptor else None
        return DepthPrediction(depth_np, K_out, desc_np)

    def predict_depth(self, images, K=None, out_size=None) -> tuple[np.ndarray, np.ndarray | None]:
        """(depth (N, H_out, W_out) float32, K_out) — see ``predict``."""
        p = self.predict(images, K, out_size)
        return p.depth, p.K

    @torch.inference_mode()
    def descriptor(self, images) -> np.ndarray:
        """(N, 512) float32 L2-normalised global descriptors: the last encoder feature map of
        DepthNet, average-pooled (for loop-closure candidates; compare with a dot product)."""
        x = self._to_batch(images, "images")
        out = []
        for sl in self._chunks(x.shape[0]):
            xm = self._to_model_input(x[sl])
            if self._runtime is not None:  # the exported graph computes depth alongside
                desc = self._runtime.depth(xm)[1]
            else:
                with self._autocast():
                    desc = DepthNet.global_descriptor(self.depth_net.encode(xm))
            out.append(desc.cpu())
        return torch.cat(out).numpy()

    @torch.inference_mode()
    def predict_poses(self, imgs_tgt, imgs_ref) -> np.ndarray:
        """T_ref_tgt (N, 4, 4) float64 for N frame pairs (maps target-camera points into the
        reference camera; chain as T_world_tgt = T_world_ref @ T_ref_tgt)."""
        if not self.has_pose:
            raise ValueError("this predictor has no PoseNet (built from a DepthNet alone)")
        tgt = self._to_batch(imgs_tgt, "img_tgt")
        ref = self._to_batch(imgs_ref, "img_ref")
        if tgt.shape != ref.shape:
            raise ValueError(f"img_tgt and img_ref must have the same shape, got {tuple(tgt.shape)} and {tuple(ref.shape)}")
        out = []
        for sl in self._chunks(tgt.shape[0]):
            vec = self._infer_pose(self._to_model_input(tgt[sl]), self._to_model_input(ref[sl]))
            out.append(pose_vec_to_mat(vec.double().cpu()))
        return torch.cat(out).numpy()

    def predict_pose(self, img_tgt, img_ref) -> np.ndarray:
        """T_ref_tgt (4, 4) float64 of one pair of (H, W, 3) frames."""
        shape = tuple(img_tgt.shape) if hasattr(img_tgt, "shape") else np.shape(img_tgt)
        if isinstance(img_tgt, (list, tuple)) or len(shape) != 3:
            raise ValueError(f"img_tgt must be one (H, W, 3) frame, got shape {shape}; use predict_poses")
        return self.predict_poses(img_tgt, img_ref)[0]

    def model_K(self, K, image_size: Sequence[int]) -> np.ndarray:
        """Intrinsics at the model's resolution for frames of ``image_size`` (W, H) with intrinsics K."""
        w_in, h_in = _check_size(image_size, "image_size")
        return scale_intrinsics(self._check_K(K, 1 if np.ndim(K) == 2 else len(K)), self.size[0] / w_in, self.size[1] / h_in)
