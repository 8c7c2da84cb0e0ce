"""Deployment export: DepthNet and PoseNet to ONNX (default) or TorchScript.

File naming for ``export_models(model, "OUT.onnx")``:
- ``OUT.onnx``: DepthNet. Input ``image`` (B, 3, H, W) float32 in [0, 1] at the checkpoint's
  resolution (normalisation is inside the graph); output ``depth`` (B, 1, H, W), network units.
- ``OUT.pose.onnx``: PoseNet. Inputs ``img_tgt``, ``img_ref`` as above; output ``pose`` (B, 6) =
  (t, axis-angle) of T_ref_tgt (see depth.PoseNet).
The batch axis is dynamic; H and W are fixed. The model config (resolution, depth range, encoder)
goes into the ONNX metadata (``scvo.model_config``, JSON). TorchScript (``format="torchscript"``)
writes ``OUT.pt`` and ``OUT.pose.pt`` with the same inputs/outputs (torch.jit is deprecated as of
torch 2.13; ONNX is the supported route).

onnx/onnxruntime are optional (``pip install 'scvo[export]'``); they are imported here, lazily.
"""

from __future__ import annotations

import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from depth.checkpoint import Checkpoint, load_checkpoint
from scvo_base.config import config_to_dict
from depth.depth_net import DepthNet
from depth.pose_net import PoseNet

ONNX_OPSET = 17
FORMATS = ("onnx", "torchscript")


class ExportError(ValueError):
    """The export cannot be done as asked (missing optional package, bad path, parity failure)."""


@dataclass
class ExportResult:
    depth_path: Path
    pose_path: Path | None
    format: str
    max_abs_diff: dict[str, float] | None = None  # runtime vs PyTorch on a random batch, when verified


SUFFIXES = {"onnx": ".onnx", "torchscript": ".pt"}


def pose_path_for(depth_path: str | os.PathLike) -> Path:
    """``OUT.onnx`` -> ``OUT.pose.onnx`` (``OUT.pt`` -> ``OUT.pose.pt``)."""
    p = Path(depth_path)
    return p.with_name(f"{p.stem}.pose{p.suffix}")


def output_paths(out_path: str | os.PathLike, format: str) -> tuple[Path, Path]:
    """The DepthNet and PoseNet files for ``out_path``, named by format: ``OUT.onnx`` / ``OUT.pose.onnx``
    for ONNX, ``OUT.pt`` / ``OUT.pose.pt`` for TorchScript, whichever of the two suffixes (or none)
    ``out_path`` has (``m.onnx`` with torchscript -> ``m.pt``: a file's name says what it holds)."""
    if format not in FORMATS:
        raise ExportError(f"format must be one of {', '.join(FORMATS)}, got {format!r}")
    p = Path(out_path)
    stem = p.name[: -len(p.suffix)] if p.suffix.lower() in (*SUFFIXES.values(), ".pt2") else p.name
    depth = p.with_name(stem + SUFFIXES[format])
    return depth, pose_path_for(depth)


def _require(module: str):
    import importlib

    try:
        return importlib.import_module(module)
    except ModuleNotFoundError:
        raise ExportError(f"this needs the optional package '{module}': pip install 'scvo[export]'") from None


def _nets(model) -> tuple[DepthNet, PoseNet | None]:
    if isinstance(model, (str, os.PathLike)):
        model = load_checkpoint(model)
    if isinstance(model, Checkpoint):
        return model.depth_net, model.pose_net
    if isinstance(model, DepthNet):
        return model, None
    depth_net, pose_net = model
    return depth_net, pose_net


def _example(cfg, batch: int, seed: int = 0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.rand(batch, 3, cfg.height, cfg.width, generator=gen)


def _export_onnx(net: torch.nn.Module, args: tuple, path: Path, input_names, output_names, cfg) -> None:
    onnx = _require("onnx")
    dynamic = {name: {0: "batch"} for name in (*input_names, *output_names)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript-based exporter is deprecated but needs no onnxscript
        torch.onnx.export(
            net, args, str(path), dynamo=False, opset_version=ONNX_OPSET,
            input_names=list(input_names), output_names=list(output_names), dynamic_axes=dynamic,
            do_constant_folding=True,
        )
    model = onnx.load(str(path))
    onnx.checker.check_model(model)
    onnx.helper.set_model_props(
        model,
        {"scvo.model_config": json.dumps(config_to_dict(cfg)), "scvo.input_range": "float32 [0, 1], RGB"},
    )
    onnx.save(model, str(path))


def _run_onnx(path: Path, feeds: dict[str, np.ndarray], threads: int | None) -> np.ndarray:
    ort = _require("onnxruntime")
    so = ort.SessionOptions()
    if threads:
        so.intra_op_num_threads = threads
    sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    return sess.run(None, feeds)[0]


def _check_destination(paths: list[Path], overwrite: bool) -> None:
    """Refuse folders, existing files (unless ``overwrite``) and places that cannot be written,
    before any work."""
    for p in paths:
        if p.is_dir():
            raise ExportError(f"{p}: is a folder; give a file name such as {p / 'model.onnx'}")
        if p.exists() and not overwrite:
            raise ExportError(f"{p}: exists; pass overwrite=True (--overwrite) to replace it")
    parent = paths[0].parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        probe = parent / f".{paths[0].name}.{os.getpid()}.probe"
        probe.open("wb").close()
        probe.unlink()
    except OSError as exc:
        raise ExportError(f"{paths[0]}: cannot write there ({exc.strerror or exc})") from None


def _tmp_name(path: Path) -> Path:
    # same folder (os.replace is atomic), same suffix (the exporters look at it)
    return path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")


def export_models(
    model,
    out_path: str | os.PathLike,
    *,
    format: str = "onnx",
    verify: bool = True,
    verify_batch: int = 2,
    threads: int | None = None,
    overwrite: bool = False,
) -> ExportResult:
    """Export DepthNet and PoseNet to ``output_paths(out_path, format)`` (``OUT.onnx`` /
    ``OUT.pose.onnx``, or ``OUT.pt`` / ``OUT.pose.pt`` for TorchScript).

    ``model``: a Checkpoint, a checkpoint path, (DepthNet, PoseNet) or a DepthNet alone. Existing
    files are refused unless ``overwrite``. Files are written under temporary names and renamed
    once written (and verified), so a failure leaves neither a half file nor a replaced one. With
    ``verify``, runs the exported files (onnxruntime / torch.jit.load) on a random batch and
    raises ExportError if they differ from PyTorch by more than 1e-4 relative to the depth range
    (depth) or 1e-5 (pose vector).
    """
    if Path(out_path).is_dir():
        raise ExportError(f"{out_path}: is a folder; give a file name such as {Path(out_path) / 'model.onnx'}")
    depth_out, pose_out = output_paths(out_path, format)
    depth_net, pose_net = _nets(model)
    if pose_net is None:
        pose_out = None
    _check_destination([depth_out] + ([pose_out] if pose_out is not None else []), overwrite)
    if format == "onnx":
        _require("onnx")
    depth_net, pose_net = depth_net.eval().cpu(), None if pose_net is None else pose_net.eval().cpu()
    cfg = depth_net.cfg
    x_tgt, x_ref = _example(cfg, 1, 0), _example(cfg, 1, 1)
    tmp = ExportResult(_tmp_name(depth_out), None if pose_out is None else _tmp_name(pose_out), format)
    try:
        with torch.inference_mode():
            if format == "onnx":
                _export_onnx(depth_net, (x_tgt,), tmp.depth_path, ["image"], ["depth"], cfg)
                if pose_net is not None:
                    _export_onnx(pose_net, (x_tgt, x_ref), tmp.pose_path, ["img_tgt", "img_ref"], ["pose"], cfg)
            else:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    torch.jit.save(torch.jit.trace(depth_net, (x_tgt,)), str(tmp.depth_path))
                    if pose_net is not None:
                        torch.jit.save(torch.jit.trace(pose_net, (x_tgt, x_ref)), str(tmp.pose_path))
        try:
            diffs = verify_export(tmp, depth_net, pose_net, batch=verify_batch, threads=threads) if verify else None
        except ExportError as exc:  # name the file the user asked for, not the temporary one
            msg = str(exc).replace(str(tmp.depth_path), str(depth_out))
            raise ExportError(msg if tmp.pose_path is None else msg.replace(str(tmp.pose_path), str(pose_out))) from None
        for src, dst in ((tmp.depth_path, depth_out), (tmp.pose_path, pose_out)):
            if src is not None:
                os.replace(src, dst)
    except OSError as exc:
        raise ExportError(f"{depth_out}: writing the export failed ({exc.strerror or exc})") from None
    finally:
        for p in (tmp.depth_path, tmp.pose_path):
            if p is not None and p.exists():
                p.unlink()
    return ExportResult(depth_out, pose_out, format, diffs)


def verify_export(
    result: ExportResult, depth_net: DepthNet, pose_net: PoseNet | None, batch: int = 2, threads: int | None = None
) -> dict[str, float]:
    """Max |exported - PyTorch| on a random batch (a batch size other than the traced one, to
    exercise the dynamic axis). Raises ExportError beyond tolerance."""
    cfg = depth_net.cfg
    x_tgt, x_ref = _example(cfg, batch, 2), _example(cfg, batch, 3)
    with torch.inference_mode():
        ref_depth = depth_net(x_tgt).numpy()
        ref_pose = None if pose_net is None else pose_net(x_tgt, x_ref).numpy()
        if result.format == "onnx":
            got_depth = _run_onnx(result.depth_path, {"image": x_tgt.numpy()}, threads)
            got_pose = None if pose_net is None else _run_onnx(
                result.pose_path, {"img_tgt": x_tgt.numpy(), "img_ref": x_ref.numpy()}, threads
            )
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)  # torch.jit is deprecated in torch 2.13
                got_depth = torch.jit.load(str(result.depth_path))(x_tgt).numpy()
                got_pose = None if pose_net is None else torch.jit.load(str(result.pose_path))(x_tgt, x_ref).numpy()
    diffs = {"depth": float(np.abs(got_depth - ref_depth).max())}
    depth_tol = 1e-4 * (cfg.max_depth - cfg.min_depth)
    if got_depth.shape != ref_depth.shape or diffs["depth"] > depth_tol:
        raise ExportError(f"{result.depth_path}: exported depth differs from PyTorch by {diffs['depth']:.3g} (> {depth_tol:.3g})")
    if pose_net is not None:
        diffs["pose"] = float(np.abs(got_pose - ref_pose).max())
        if got_pose.shape != ref_pose.shape or diffs["pose"] > 1e-5:
            raise ExportError(f"{result.pose_path}: exported pose differs from PyTorch by {diffs['pose']:.3g} (> 1e-05)")
    return diffs
