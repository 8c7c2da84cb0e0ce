"""Pseudo-depth teachers: frozen single-image depth models, or maps a user computed elsewhere.

A teacher has a ``name`` (its cache folder), a ``kind`` ("depth": larger = farther, or "disparity":
larger = nearer), ``settings()`` (what the cache manifest records, so a cache made with other settings
is never mixed in), ``needs_image`` (False when it reads files and the image need not be decoded),
``for_sequence(seq)`` (the teacher to use on one sequence) and ``predict(image, frame_id)`` -> a
float32 (h, w) depth-like map at the teacher's own resolution (the cache resizes it). No teacher
downloads anything: models are local files.

Precomputed maps (``folder:PATH``), the format a user exports from LeReS / DPT / Depth Anything:
- one file per frame named ``<frame_id><ext>`` where frame_id is the sequence's frame key (the image
  file stem, e.g. ``rgb/1305031102.175304.png`` -> ``1305031102.175304``);
- ext one of ``.npy`` (float, (H, W), (1, H, W) or (H, W, 1)), ``.pfm`` (as MiDaS/DPT write it),
  ``.tif``/``.tiff`` (float32), ``.png`` (8- or 16-bit single channel; the scale does not matter
  since pseudo-depth is only used up to scale);
- any resolution (resized to the image on load), covering the whole image as the sequence opens it;
- ``kind`` says whether the values are depth or disparity (see ``convert.py`` for the conversion and
  why a shift-free output is preferable).
``{seq}`` in PATH is replaced by the sequence folder, so one spec serves several sequences.
"""

from __future__ import annotations

import copy
import hashlib
import os
import warnings
from pathlib import Path
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from training.pseudo_depth.config import PseudoDepthConfig
from training.pseudo_depth.convert import to_depth_like

MAP_EXTENSIONS = (".npy", ".pfm", ".tif", ".tiff", ".png")
TEACHER_TYPES = ("synthetic", "folder", "torchscript", "onnx")


@runtime_checkable
class Teacher(Protocol):
    name: str
    kind: str
    needs_image: bool

    def settings(self) -> dict: ...

    def for_sequence(self, seq) -> "Teacher": ...

    def predict(self, image: np.ndarray | None, frame_id: str) -> np.ndarray: ...


def read_depth_map(path: str | os.PathLike) -> np.ndarray:
    """Read one precomputed map (.npy/.pfm/.tif/.tiff/.png) as float32 (H, W); errors name the file."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".npy":
        try:
            x = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise ValueError(f"{path}: not a readable .npy array ({exc})") from None
    elif ext in MAP_EXTENSIONS:
        x = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if x is None:
            raise ValueError(f"{path}: cannot be read as an image")
    else:
        raise ValueError(f"{path}: unsupported map format {ext!r} (expected one of {', '.join(MAP_EXTENSIONS)})")
    x = np.squeeze(np.asarray(x))
    if x.ndim != 2:
        raise ValueError(f"{path}: expected a single-channel map, got shape {tuple(x.shape)}")
    return x.astype(np.float32)


def _file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class FolderTeacher:
    """Precomputed maps ``<path>/<frame_id><ext>`` (see the module docstring for the format)."""

    needs_image = False

    def __init__(self, path: str | os.PathLike, kind: str = "depth", ext: str | None = None, name: str | None = None):
        if kind not in ("depth", "disparity"):
            raise ValueError(f"teacher kind must be 'depth' or 'disparity', got {kind!r}")
        if ext is not None and ext.lower() not in MAP_EXTENSIONS:
            raise ValueError(f"map extension {ext!r} is not one of {', '.join(MAP_EXTENSIONS)}")
        self.path_template = str(path)
        self.kind = kind
        self.ext = ext  # as given (None = the first of MAP_EXTENSIONS found, then kept for all frames)
        self._found_ext = ext
        self.name = name or f"folder-{Path(self.path_template.replace('{seq}', 'seq')).name}"
        self._bound: Path | None = None if "{seq}" in self.path_template else Path(self.path_template)

    @property
    def folder(self) -> Path:
        if self._bound is None:
            raise ValueError(f"teacher path {self.path_template!r} contains {{seq}}: call for_sequence(seq) first")
        return self._bound

    def settings(self) -> dict:
        return {"type": "folder", "path": self.path_template, "kind": self.kind, "ext": self.ext}

    def for_sequence(self, seq) -> "FolderTeacher":
        folder = Path(self.path_template.replace("{seq}", str(seq.path)))
        if not folder.is_dir():
            raise ValueError(f"pseudo-depth folder {folder} does not exist (teacher {self.name})")
        out = copy.copy(self)  # same settings (those the user gave), bound to this sequence's folder
        out._bound = folder
        return out

    def map_path(self, frame_id: str) -> Path | None:
        """The file for ``frame_id``, or None. The extension found first is kept for all frames."""
        folder = self.folder
        if self._found_ext is not None:
            p = folder / f"{frame_id}{self._found_ext}"
            return p if p.is_file() else None
        for ext in MAP_EXTENSIONS:
            p = folder / f"{frame_id}{ext}"
            if p.is_file():
                self._found_ext = ext
                return p
        return None

    def missing(self, frame_ids) -> list[str]:
        return [f for f in frame_ids if self.map_path(f) is None]

    def predict(self, image: np.ndarray | None, frame_id: str) -> np.ndarray:
        p = self.map_path(frame_id)
        if p is None:
            raise ValueError(
                f"{self.folder}: no map for frame {frame_id!r} (expected {frame_id}"
                f"{self._found_ext or '{' + ','.join(MAP_EXTENSIONS) + '}'})"
            )
        return to_depth_like(read_depth_map(p), self.kind, where=str(p))


class SyntheticTeacher(FolderTeacher):
    """The synthetic generator's simulated teacher output: ``<seq>/pseudo_depth/<frame_id>.npy``."""

    def __init__(self, name: str | None = None):
        super().__init__("{seq}/pseudo_depth", kind="depth", ext=".npy", name=name or "synthetic")

    def settings(self) -> dict:
        return {"type": "synthetic", "path": self.path_template, "kind": self.kind, "ext": self.ext}


class _ModelTeacher:
    """Shared pre/post-processing of model teachers: RGB uint8 -> (1, 3, h, w) normalised float32."""

    needs_image = True
    type_name = "model"

    def __init__(self, path, kind, input_size, mean, std, name):
        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(f"teacher model file {self.path} not found")
        if kind not in ("depth", "disparity"):
            raise ValueError(f"teacher kind must be 'depth' or 'disparity', got {kind!r}")
        if input_size is not None:
            w, h = (int(v) for v in input_size)
            if w <= 0 or h <= 0:
                raise ValueError(f"teacher input size must be positive, got {input_size}")
            input_size = (w, h)
        self.kind = kind
        self.input_size = input_size
        self.mean = np.asarray(mean, np.float32).reshape(3)
        self.std = np.asarray(std, np.float32).reshape(3)
        self.name = name or f"{self.type_name}-{self.path.stem}"
        self._digest = _file_digest(self.path)

    def settings(self) -> dict:
        return {
            "type": self.type_name,
            "path": str(self.path.resolve()),
            "sha256": self._digest,
            "kind": self.kind,
            "input_size": list(self.input_size) if self.input_size else None,
            "mean": self.mean.tolist(),
            "std": self.std.tolist(),
        }

    def for_sequence(self, seq):
        return self

    def _input(self, image: np.ndarray) -> np.ndarray:
        if image is None or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"teacher {self.name}: expected an (H, W, 3) RGB image, got {getattr(image, 'shape', None)}")
        if self.input_size is not None and (image.shape[1], image.shape[0]) != self.input_size:
            shrink = self.input_size[0] < image.shape[1]
            image = cv2.resize(image, self.input_size, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        x = image.astype(np.float32) / (255.0 if image.dtype == np.uint8 else 1.0)
        x = (x - self.mean) / self.std
        return np.ascontiguousarray(x.transpose(2, 0, 1)[None])

    def _output(self, y, frame_id: str) -> np.ndarray:
        return to_depth_like(np.asarray(y, dtype=np.float32), self.kind, where=f"teacher {self.name} on frame {frame_id}")


class TorchScriptTeacher(_ModelTeacher):
    """A local TorchScript (``torch.jit.save``) or torch.export (``torch.export.save``, .pt2) model.

    Called as ``model(x)`` with x (1, 3, h, w) float32 normalised RGB; the output (or the first tensor
    of a tuple/list/dict output) must hold one (h', w') map, e.g. (1, 1, h', w') or (1, h', w').
    """

    type_name = "torchscript"

    def __init__(self, path, kind="depth", input_size=None, mean=(0.485, 0.456, 0.406),
                 std=(0.229, 0.224, 0.225), device="cpu", name=None):
        super().__init__(path, kind, input_size, mean, std, name)
        import torch

        self._torch = torch
        self.device = torch.device(device)
        try:
            if self.path.suffix == ".pt2":
                self.model = torch.export.load(str(self.path)).module()
            else:
                with warnings.catch_warnings():  # torch.jit is deprecated but still the common export
                    warnings.simplefilter("ignore", DeprecationWarning)
                    self.model = torch.jit.load(str(self.path), map_location=self.device)
        except Exception as exc:  # torch raises RuntimeError/ValueError/zipfile errors for foreign files
            raise ValueError(f"{self.path}: cannot load as a TorchScript/torch.export model: {exc}") from None
        if hasattr(self.model, "eval") and self.path.suffix != ".pt2":
            self.model.eval()
        self.model = self.model.to(self.device)

    def predict(self, image: np.ndarray | None, frame_id: str = "") -> np.ndarray:
        torch = self._torch
        x = torch.from_numpy(self._input(image)).to(self.device)
        with torch.inference_mode():
            y = self.model(x)
        if isinstance(y, dict):
            y = next(iter(y.values()))
        if isinstance(y, (tuple, list)):
            y = y[0]
        return self._output(y.detach().float().cpu().numpy(), frame_id)


class OnnxTeacher(_ModelTeacher):
    """A local ONNX model run with onnxruntime (CPU). Same input/output contract as TorchScriptTeacher;
    with a fixed input shape in the model and no ``input_size``, the model's own size is used."""

    type_name = "onnx"

    def __init__(self, path, kind="depth", input_size=None, mean=(0.485, 0.456, 0.406),
                 std=(0.229, 0.224, 0.225), name=None):
        super().__init__(path, kind, input_size, mean, std, name)
        try:
            import onnxruntime as ort
        except ImportError:
            raise ValueError(
                "the onnx teacher needs onnxruntime, which is not installed (pip install onnxruntime, "
                "or install scvo with the 'export' extra)"
            ) from None
        try:
            self.session = ort.InferenceSession(str(self.path), providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types for invalid models
            raise ValueError(f"{self.path}: cannot load as an ONNX model: {exc}") from None
        inp = self.session.get_inputs()[0]
        self.input_name = inp.name
        shape = list(inp.shape)
        if self.input_size is None and len(shape) == 4 and all(isinstance(s, int) for s in shape[2:]):
            self.input_size = (int(shape[3]), int(shape[2]))

    def predict(self, image: np.ndarray | None, frame_id: str = "") -> np.ndarray:
        y = self.session.run(None, {self.input_name: self._input(image)})[0]
        return self._output(y, frame_id)


def parse_teacher_spec(spec: str) -> tuple[str, str]:
    """'onnx:model.onnx' -> ('onnx', 'model.onnx'); 'synthetic' -> ('synthetic', '')."""
    spec = (spec or "").strip()
    kind, sep, arg = spec.partition(":")
    kind = kind.strip().lower()
    if kind not in TEACHER_TYPES:
        raise ValueError(
            f"unknown teacher {spec!r}: expected synthetic, folder:PATH, torchscript:FILE or onnx:FILE"
        )
    if kind == "synthetic":
        if arg:
            raise ValueError(f"teacher 'synthetic' takes no argument, got {spec!r}")
        return kind, ""
    if not arg:
        raise ValueError(f"teacher {kind!r} needs a path: {kind}:PATH")
    return kind, arg


def teacher_name(cfg: PseudoDepthConfig) -> str:
    """The cache folder name a teacher spec gets, without loading the model."""
    if cfg.name:
        return cfg.name
    kind, arg = parse_teacher_spec(cfg.teacher)
    if kind == "synthetic":
        return "synthetic"
    stem = Path(arg.replace("{seq}", "seq")).name if kind == "folder" else Path(arg).stem
    return f"{kind}-{stem}"


def make_teacher(cfg: PseudoDepthConfig) -> Teacher:
    """Build the teacher a config describes (models are loaded here, once)."""
    kind, arg = parse_teacher_spec(cfg.teacher)
    name = teacher_name(cfg)
    if kind == "synthetic":
        return SyntheticTeacher(name=name)
    if kind == "folder":
        return FolderTeacher(arg, kind=cfg.kind, name=name)
    if kind == "torchscript":
        return TorchScriptTeacher(arg, cfg.kind, cfg.input_size, cfg.mean, cfg.std, cfg.device, name=name)
    return OnnxTeacher(arg, cfg.kind, cfg.input_size, cfg.mean, cfg.std, name=name)
