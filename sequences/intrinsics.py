"""Camera intrinsics: parsing, dataset calibrations, field-of-view guesses, crop/resize plans.

Pixel convention (same as ``depth.geometry``): integer coordinates are pixel *centres*. Resizing
by (sx, sy) maps u to (u + 0.5)·sx − 0.5, so cx' = (cx + 0.5)·sx − 0.5 and fx' = fx·sx; cropping
at (x0, y0) shifts cx, cy by −x0, −y0. This module is numpy-only; ``scale_intrinsics`` is the one
implementation in ``scvo_base.intrinsics`` (``depth.geometry`` re-exports the same function).
"""

from __future__ import annotations

import math
import os
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scvo_base.intrinsics import scale_intrinsics  # noqa: F401  (re-exported: sequences.intrinsics.scale_intrinsics)
from sequences.errors import SequenceError


class GuessWarning(UserWarning):
    """A value was guessed (intrinsics from a field of view, a frame rate): results are approximate."""


# --- building and parsing K ------------------------------------------------------------------------


def K_from_params(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)


def as_K(value, where: str) -> np.ndarray:
    """A 3x3 K from a 3x3 array/nested list or a flat [fx, fy, cx, cy]; ``where`` names the source."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise SequenceError(f"{where}: expected a 3x3 matrix or [fx, fy, cx, cy], got {value!r}") from None
    if arr.shape == (4,):
        arr = K_from_params(*arr)
    elif arr.shape == (9,):
        arr = arr.reshape(3, 3)
    if arr.shape != (3, 3):
        raise SequenceError(
            f"{where}: expected a 3x3 matrix or [fx, fy, cx, cy], got an array of shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise SequenceError(f"{where}: intrinsics contain a non-finite value: {arr.tolist()}")
    if arr[0, 0] <= 0 or arr[1, 1] <= 0:
        raise SequenceError(f"{where}: focal lengths must be positive, got fx={arr[0, 0]}, fy={arr[1, 1]}")
    if not np.allclose(arr[2], [0, 0, 1]) or arr[1, 0] != 0:
        raise SequenceError(f"{where}: not an intrinsics matrix (last row must be 0 0 1): {arr.tolist()}")
    return arr


def read_K_file(path: str | os.PathLike) -> np.ndarray:
    """Read a 3x3 K from a text file (``cam.txt``: 3 rows of 3 numbers; a single line of
    ``fx fy cx cy`` or 9 numbers is accepted too). '#' comments are ignored."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SequenceError(f"{path}: intrinsics file not found") from None
    except (UnicodeDecodeError, IsADirectoryError):
        raise SequenceError(f"{path}: not a text file of intrinsics") from None
    values, per_line = [], []
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.split("#", 1)[0].strip()
        if not s:
            continue
        toks = s.replace(",", " ").split()
        for tok in toks:
            try:
                values.append(float(tok))
            except ValueError:
                raise SequenceError(f"{path}:{lineno}: not a number: {tok!r}") from None
        per_line.append(len(toks))
    # accepted shapes: 3 rows of 3, one line of 9, one line of fx fy cx cy
    if per_line == [3, 3, 3] or per_line == [9] or per_line == [4]:
        return as_K(values, str(path))
    if len(per_line) > 1:
        shape = f"{len(per_line)}x{per_line[0]}" if len(set(per_line)) == 1 else f"rows of {'/'.join(map(str, per_line))} numbers"
        raise SequenceError(f"{path}: not a 3x3 matrix (found {len(values)} numbers in {shape}); expected 3 rows of "
                            "3 numbers, or one line fx fy cx cy")
    raise SequenceError(f"{path}: expected a 3x3 matrix (9 numbers) or fx fy cx cy, found {len(values)} numbers")


def read_kitti_calib(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """KITTI ``calib.txt``: lines ``P0: 12 numbers`` ... -> {"P0": (3, 4), ...}."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SequenceError(f"{path}: calibration file not found") from None
    out = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        key, sep, rest = s.partition(":")
        if not sep:
            raise SequenceError(f"{path}:{lineno}: expected 'NAME: 12 numbers', got {s[:60]!r}")
        try:
            vals = [float(v) for v in rest.split()]
        except ValueError:
            raise SequenceError(f"{path}:{lineno}: not a number in {s[:60]!r}") from None
        if len(vals) == 12:
            out[key.strip()] = np.asarray(vals, dtype=np.float64).reshape(3, 4)
        # other entries (Tr: 12 numbers is also 3x4, kept; R0_rect 9 numbers) are not needed here
    return out


def kitti_camera_from_P(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rectified KITTI projection P = K [I | t] -> (K, T_cam_cam0) where x_cam = x_cam0 + t."""
    K = P[:, :3].copy()
    t = np.linalg.solve(K, P[:, 3])
    T_cam_cam0 = np.eye(4)
    T_cam_cam0[:3, 3] = t
    return K, T_cam_cam0


def fov_K(width: int, height: int, fov_deg: float) -> np.ndarray:
    """Square-pixel pinhole K with the given *horizontal* field of view, principal point centred."""
    if not 1.0 < fov_deg < 179.0:
        raise SequenceError(f"fov_deg: expected a horizontal field of view in (1, 179) degrees, got {fov_deg}")
    f = (width / 2.0) / math.tan(math.radians(fov_deg) / 2.0)
    return K_from_params(f, f, (width - 1) / 2.0, (height - 1) / 2.0)


def as_distortion(value, where: str) -> np.ndarray | None:
    """OpenCV distortion [k1, k2, p1, p2(, k3, ...)] as float64, or None when all zero."""
    if value is None:
        return None
    try:
        d = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise SequenceError(f"{where}: expected a list of distortion coefficients [k1, k2, p1, p2, k3], got {value!r}") from None
    if len(d) not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
        raise SequenceError(
            f"{where}: expected 4, 5, 8, 12 or 14 finite OpenCV distortion coefficients (k1 k2 p1 p2 [k3 ...]), got {d.tolist()}"
        )
    return None if not np.any(d) else d


def as_transform(value, where: str) -> np.ndarray:
    """A rigid 4x4 from a 4x4 or 3x4 list; the rotation must be orthonormal."""
    try:
        T = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise SequenceError(f"{where}: expected a 4x4 (or 3x4) rigid transform, got {value!r}") from None
    if T.shape == (3, 4):
        T = np.vstack([T, [0, 0, 0, 1]])
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise SequenceError(f"{where}: expected a 4x4 (or 3x4) rigid transform, got shape {T.shape}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0 or not np.allclose(T[3], [0, 0, 0, 1]):
        raise SequenceError(f"{where}: not a rigid transform (rotation must be orthonormal, last row 0 0 0 1)")
    return T


# --- resizing and cropping -------------------------------------------------------------------------


def crop_intrinsics(K: np.ndarray, x0: int, y0: int) -> np.ndarray:
    K2 = np.array(K, dtype=np.float64, copy=True)
    K2[..., 0, 2] -= x0
    K2[..., 1, 2] -= y0
    return K2


@dataclass(frozen=True)
class ResizePlan:
    """Crop ``box`` = (x0, y0, w, h) out of a ``src_size`` image, then resize it to ``out_size``."""

    src_size: tuple[int, int]  # (W, H)
    box: tuple[int, int, int, int]  # (x0, y0, w, h) in source pixels
    out_size: tuple[int, int]  # (W, H)

    @property
    def is_identity(self) -> bool:
        return self.box == (0, 0, *self.src_size) and self.out_size == self.src_size

    @property
    def scale(self) -> tuple[float, float]:
        return self.out_size[0] / self.box[2], self.out_size[1] / self.box[3]

    @property
    def shrinks(self) -> bool:
        sx, sy = self.scale
        return sx <= 1.0 and sy <= 1.0

    def apply_K(self, K: np.ndarray) -> np.ndarray:
        sx, sy = self.scale
        return scale_intrinsics(crop_intrinsics(K, self.box[0], self.box[1]), sx, sy)


def plan_resize(src_size: tuple[int, int], out_size: tuple[int, int] | None, crop="center") -> ResizePlan:
    """How to get from ``src_size`` to ``out_size`` (both (W, H)).

    ``crop``: "center" (default; None means the same) crops the largest centred window with the
    target aspect ratio first, so pixels stay square; "none" stretches the whole image (K gets
    fx/fy scaled differently); a tuple (x0, y0, w, h) crops that window (in source pixels) first.
    """
    W0, H0 = int(src_size[0]), int(src_size[1])
    W, H = (W0, H0) if out_size is None else (int(out_size[0]), int(out_size[1]))
    if W <= 0 or H <= 0:
        raise SequenceError(f"size: expected positive (W, H), got {out_size}")
    if crop is None or crop == "center":
        if out_size is None or W * H0 == H * W0:
            box = (0, 0, W0, H0)
        elif W0 * H > H0 * W:  # source wider than target: crop columns
            cw = max(1, round(H0 * W / H))
            box = ((W0 - cw) // 2, 0, cw, H0)
        else:
            ch = max(1, round(W0 * H / W))
            box = (0, (H0 - ch) // 2, W0, ch)
    elif crop == "none":
        box = (0, 0, W0, H0)
    elif isinstance(crop, (tuple, list)) and len(crop) == 4:
        x0, y0, cw, ch = (int(v) for v in crop)
        if x0 < 0 or y0 < 0 or cw <= 0 or ch <= 0 or x0 + cw > W0 or y0 + ch > H0:
            raise SequenceError(f"crop: box {tuple(crop)} (x0, y0, w, h) does not fit in a {W0}x{H0} image")
        box = (x0, y0, cw, ch)
        if out_size is None:
            W, H = cw, ch
    else:
        raise SequenceError(f"crop: expected 'center', 'none' or (x0, y0, w, h), got {crop!r}")
    return ResizePlan((W0, H0), box, (W, H))


# --- dataset calibrations chosen from the path -----------------------------------------------------


@dataclass(frozen=True)
class DatasetCamera:
    """Calibration that a dataset's name implies (the folder has no intrinsics of its own)."""

    name: str
    K: np.ndarray | None = None  # RGB camera, at `size`
    distortion: np.ndarray | None = None
    depth_scale: float | None = None  # raw depth units per metre
    depth_invalid: tuple[float, ...] = ()
    # Set when the depth images are NOT registered to the RGB camera (7-Scenes): the depth camera's
    # K (replaced by the folder's cam.txt when it has one) and the extrinsic.
    depth_K: np.ndarray | None = None
    T_rgb_depth: np.ndarray | None = None
    source: str = ""
    notes: tuple[str, ...] = field(default_factory=tuple)


# TUM RGB-D calibrated intrinsics, https://cvg.cit.tum.de/data/datasets/rgbd-dataset/file_formats
# (values in ../shared/docs/conventions.md); depth is registered to RGB by the sensor driver.
_TUM_SOURCE = "TUM RGB-D calibration (cvg.cit.tum.de file_formats page)"
TUM_FR1 = DatasetCamera(
    "TUM fr1", K_from_params(517.3, 516.5, 318.6, 255.3),
    np.array([0.2624, -0.9531, -0.0054, 0.0026, 1.1633]), 5000.0, source=_TUM_SOURCE,
)
TUM_FR2 = DatasetCamera(
    "TUM fr2", K_from_params(520.9, 521.0, 325.1, 249.7),
    np.array([0.2312, -0.7849, -0.0033, -0.0001, 0.9172]), 5000.0, source=_TUM_SOURCE,
)
TUM_FR3 = DatasetCamera(  # fr3 images are already undistorted
    "TUM fr3", K_from_params(535.4, 539.2, 320.1, 247.6), None, 5000.0, source=_TUM_SOURCE,
)
# BONN RGB-D Dynamic dataset: the published calibration of its Asus Xtion (the dataset page
# https://www.ipb.uni-bonn.de/data/rgbd-dynamic-dataset/ and its intrinsics file), TUM format and
# depth scale 5000; depth registered to RGB.
BONN = DatasetCamera(
    "BONN RGB-D Dynamic", K_from_params(542.822841, 542.576870, 315.593520, 237.756098),
    np.array([0.039903, -0.099343, -0.000730, -0.000144, 0.0]), 5000.0,
    source="BONN RGB-D Dynamic dataset published calibration",
)
# Microsoft 7-Scenes: depth in millimetres (65535 = invalid) from a Kinect depth camera with
# fx=fy=585, c=(320, 240), NOT registered to RGB. The RGB camera was measured on the shared
# redkitchen excerpt (conventions.md): a depth pixel p lands at c + 0.91·(p − c) + (−7, −1) in RGB,
# i.e. K_rgb ≈ (0.91·585, 0.91·585, 313, 239) with an identity extrinsic.
SEVEN_SCENES = DatasetCamera(
    "Microsoft 7-Scenes", K_from_params(0.91 * 585.0, 0.91 * 585.0, 313.0, 239.0), None, 1000.0, (65535.0,),
    depth_K=K_from_params(585.0, 585.0, 320.0, 240.0), T_rgb_depth=np.eye(4),
    source="7-Scenes: depth camera 585/320/240; RGB camera measured on redkitchen (conventions.md)",
    notes=("RGB intrinsics are a measurement (edge matching), not a factory calibration",),
)

_RULES = [  # (regex on a lower-case path component, camera); first match wins
    (re.compile(r"(freiburg1|(^|[^a-z0-9])fr1([^0-9]|$))"), TUM_FR1),
    (re.compile(r"(freiburg2|(^|[^a-z0-9])fr2([^0-9]|$))"), TUM_FR2),
    (re.compile(r"(freiburg3|(^|[^a-z0-9])fr3([^0-9]|$))"), TUM_FR3),
    (re.compile(r"(^|[^a-z])bonn([^a-z]|$)"), BONN),
    (re.compile(r"7[-_ ]?scenes"), SEVEN_SCENES),
]
RULE_COMPONENTS = 3  # the folder and its two parents: "7scenes/redkitchen/seq-01" still matches


def dataset_camera_for_path(path: str | os.PathLike) -> DatasetCamera | None:
    """The calibration a dataset name implies, looking at the last ``RULE_COMPONENTS`` components
    of the (resolved) folder path: ``freiburg1``/``fr1`` → TUM fr1 (likewise fr2, fr3), ``bonn`` →
    BONN, ``7scenes``/``7-scenes`` → 7-Scenes. Only whole tokens count (``bonnie`` is not BONN)."""
    parts = [p.lower() for p in Path(os.path.abspath(path)).parts[-RULE_COMPONENTS:]]
    for part in reversed(parts):  # the innermost folder wins over its parents
        for rx, cam in _RULES:
            if rx.search(part):
                return cam
    return None


def warn_guess(message: str, stacklevel: int = 4) -> None:
    """Announce a guess; the default stacklevel points at the caller of ``open_sequence``."""
    warnings.warn(message, GuessWarning, stacklevel=stacklevel)


def require_stated_intrinsics(sequence, accept_guessed: bool = False, needed_for: str = "the VO", remedy: str | None = None) -> None:
    """The one rule for guessed intrinsics (``scvo run``, ``scvo adapt``, ``scvo train``,
    ``vo.run_vo``, ``training``'s data): a ValueError when the sequence states no K (it was guessed
    from a field of view) unless ``accept_guessed`` — a guessed K silently bends every pose and
    every warp. ``remedy``: how to state K where ``--intrinsics`` is not the way."""
    sensor = getattr(sequence, "sensor", None)
    if str(getattr(sensor, "K_source", "")).startswith("guess") and not accept_guessed:
        remedy = remedy or "pass --intrinsics fx,fy,cx,cy (or a file with a 3x3 K)"
        raise ValueError(
            f"{sequence.path}: no intrinsics found (cam.txt, calib.txt, sequence.yaml); {needed_for} needs them: "
            f"{remedy}, or --guess-intrinsics to accept a {sensor.fov_deg:g} deg field-of-view guess"
        )
