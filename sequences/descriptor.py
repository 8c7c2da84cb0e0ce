"""``sequence.yaml``: an optional file in a sequence folder that describes how to read it.

With it any RGB-D (or RGB) folder can be read without code. Every key is optional; values given
to ``open_sequence(...)`` (or on the command line) override the file, and the file overrides what
is detected (cam.txt, dataset-name rules), which overrides guesses. Unknown keys are an error.

.. code-block:: yaml

    format: tum            # tum | kitti | folder | video (default: detected from the folder)
    name: my_office        # shown in logs (default: the folder name)
    rgb: rgb.txt           # tum: list of "timestamp path"; folder: image directory; video: the file
    depth: depth.txt       # tum: list of "timestamp path" (16-bit PNG, or .npy float) or null
    groundtruth: groundtruth.txt   # TUM (8 columns) or KITTI (12, or 13 with time) poses, T_world_cam
    masks: mask.txt        # tum: "timestamp path" of PNGs, 255 (>127) = moving object
    times: times.txt       # kitti/folder: one timestamp (s) per frame
    depth_scale: 5000      # raw depth units per metre (TUM 5000, millimetres 1000)
    depth_invalid: [65535] # raw values that mean "no depth", besides 0
    K: [[525, 0, 319.5], [0, 525, 239.5], [0, 0, 1]]   # RGB intrinsics, or [fx, fy, cx, cy]
    distortion: [0.26, -0.95, -0.005, 0.003, 1.16]     # OpenCV k1 k2 p1 p2 [k3]; images get undistorted
    depth_K: [585, 585, 320, 240]   # depth camera intrinsics: set only when depth is NOT registered to RGB
    T_rgb_depth: [[1, 0, 0, 0.025], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]  # depth cam -> RGB cam
    fps: 30                # frame rate for folders/videos without timestamps
    synthetic: true        # informational (written by `scvo synth`)

Paths are relative to the folder holding ``sequence.yaml``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from sequences.errors import SequenceError
from sequences.intrinsics import as_distortion, as_K, as_transform

DESCRIPTOR_NAME = "sequence.yaml"
FORMATS = ("tum", "kitti", "folder", "video")


@dataclass
class SequenceDescriptor:
    path: Path | None = None  # the sequence.yaml itself (None when there is none)
    format: str | None = None
    name: str | None = None
    rgb: str | None = None
    depth: str | None = None
    groundtruth: str | None = None
    masks: str | None = None
    times: str | None = None
    depth_scale: float | None = None
    depth_invalid: tuple[float, ...] = ()
    K: np.ndarray | None = None
    distortion: np.ndarray | None = None
    depth_K: np.ndarray | None = None
    T_rgb_depth: np.ndarray | None = None
    fps: float | None = None
    synthetic: bool = False
    # keys explicitly present in the file (a key set to null, e.g. "depth: null", disables a default)
    given: frozenset = field(default_factory=frozenset)

    def has(self, key: str) -> bool:
        return key in self.given


_KEYS = [f.name for f in fields(SequenceDescriptor) if f.name not in ("path", "given")]


def read_descriptor(path: str | os.PathLike) -> SequenceDescriptor:
    """Parse and validate a ``sequence.yaml``; every error names the file (and key or line)."""
    import yaml  # only needed when a folder has a descriptor

    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SequenceError(f"{path}: file not found") from None
    except UnicodeDecodeError:
        raise SequenceError(f"{path}: not a text (YAML) file") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise SequenceError(f"{where}: invalid YAML: {problem}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise SequenceError(f"{path}: expected a mapping of keys ({', '.join(_KEYS)}), got {type(data).__name__}")
    unknown = [k for k in data if k not in _KEYS]
    if unknown:
        raise SequenceError(f"{path}: unknown key {unknown[0]!r} (known keys: {', '.join(_KEYS)})")

    def where(key):
        return f"{path}: {key}"

    d = SequenceDescriptor(path=path, given=frozenset(data))
    fmt = data.get("format")
    if fmt is not None:
        if fmt not in FORMATS:
            raise SequenceError(f"{where('format')}: expected one of {', '.join(FORMATS)}, got {fmt!r}")
        d.format = fmt
    for key in ("name", "rgb", "depth", "groundtruth", "masks", "times"):
        v = data.get(key)
        if v is not None and not isinstance(v, str):
            raise SequenceError(f"{where(key)}: expected a file or folder name (string), got {v!r}")
        setattr(d, key, v)
    d.depth_scale = _positive(data.get("depth_scale"), where("depth_scale"), "raw depth units per metre")
    d.fps = _positive(data.get("fps"), where("fps"), "frames per second")
    inv = data.get("depth_invalid")
    if inv is not None:
        inv = inv if isinstance(inv, list) else [inv]
        try:
            d.depth_invalid = tuple(float(x) for x in inv)
        except (TypeError, ValueError):
            raise SequenceError(f"{where('depth_invalid')}: expected a list of raw depth values, got {data['depth_invalid']!r}") from None
    if data.get("K") is not None:
        d.K = as_K(data["K"], where("K"))
    if data.get("depth_K") is not None:
        d.depth_K = as_K(data["depth_K"], where("depth_K"))
    d.distortion = as_distortion(data.get("distortion"), where("distortion"))
    if data.get("T_rgb_depth") is not None:
        d.T_rgb_depth = as_transform(data["T_rgb_depth"], where("T_rgb_depth"))
    syn = data.get("synthetic", False)
    if not isinstance(syn, bool):
        raise SequenceError(f"{where('synthetic')}: expected true or false, got {syn!r}")
    d.synthetic = syn
    return d


def _positive(value, where: str, what: str) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) or value <= 0:
        raise SequenceError(f"{where}: expected a positive number ({what}), got {value!r}")
    return float(value)
