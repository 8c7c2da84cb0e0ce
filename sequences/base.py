"""The ``Sequence`` every format opens to: lazy frames, timestamps, intrinsics, ground truth.

Only index data (timestamps, file names, per-frame GT poses) is kept in memory; an image is read
from disk when its frame is accessed. ``seq[i]`` returns a ``Frame``, ``seq[a:b:c]`` a view
sharing the same files, ``for frame in seq`` reads in order.

Unreadable frames (``skip_unreadable``):
- By default a missing or corrupt image/depth/mask file is a ``SequenceError`` naming the file.
- With ``skip_unreadable=True`` frames whose files are missing or empty are dropped when the
  sequence is opened (a cheap ``stat`` per file) and listed in ``.skipped`` as (path, reason), so
  ``len()`` and indices only cover frames that exist. A file that exists but fails to *decode* is
  only found when read: iteration then skips that frame (appending it to ``.skipped`` with a
  warning), while ``seq[i]`` raises ``UnreadableFrameError`` (a ``SequenceError``) for it — an index
  cannot silently return another frame; random-access users (training) can catch it.
"""

from __future__ import annotations

import copy
import os
import warnings
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from scvo_base.jsonio import jsonable
from scvo_base.limits import check_image_size
from sequences.camera import Sensor
from sequences.errors import SequenceError
from sequences.frame import Frame
from sequences.intrinsics import as_distortion, as_K, fov_K, warn_guess
from sequences.trajectory import Trajectory, read_trajectory
from sequences.transform import FrameTransform

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm", ".jp2")


class UnreadableFrameError(SequenceError):
    """A frame's image, depth or mask file exists but cannot be decoded."""


@dataclass
class SequenceOptions:
    """Options of ``open_sequence`` (the one place their defaults live)."""

    depth_scale: float | None = None  # raw depth units per metre (TUM 5000, mm 1000); overrides detection
    K: np.ndarray | None = None  # RGB intrinsics at the source resolution: 3x3 or [fx, fy, cx, cy]
    distortion: np.ndarray | None = None  # OpenCV k1 k2 p1 p2 [k3] for an explicit K (default: none)
    size: tuple[int, int] | None = None  # output (W, H); K follows
    crop: object = "center"  # "center" (None = same) | "none" (stretch) | (x0, y0, w, h)
    register_depth: bool = True  # warp unregistered depth (7-Scenes) into the RGB camera
    load_depth: bool = True  # False: ignore depth files (all RGB frames kept, no association)
    image_dtype: str = "uint8"  # "uint8" or "float32" (in [0, 1])
    skip_unreadable: bool = False  # drop missing/corrupt frames instead of failing (see module doc)
    max_diff: float = 0.02  # s, RGB-depth (and mask) association window (TUM associate.py default)
    fov_deg: float | None = None  # horizontal FOV for the intrinsics guess (default camera.DEFAULT_FOV_DEG)
    fps: float | None = None  # frame rate for folders/videos (default: the video's, else 30 announced)
    stride: int = 1  # keep every stride-th frame ...
    start: int = 0  # ... from frame `start` ...
    end: int | None = None  # ... up to (excluding) `end`; indices after association/sorting
    groundtruth: str | None = None  # a GT file to use instead of the folder's (TUM or KITTI format)
    gt_max_gap: float | None = None  # s; no GT interpolation across larger gaps (default max(0.1, 1.5 x GT spacing))
    format: str | None = None  # force tum | kitti | folder | video instead of detecting
    kitti_camera: int | None = None  # KITTI: 0..3 (default 2 = colour if image_2/ exists, else 0)
    depth_invalid: tuple[float, ...] = ()  # raw depth values that mean "no depth", besides 0

    @classmethod
    def from_kwargs(cls, **kwargs) -> "SequenceOptions":
        names = [f.name for f in fields(cls)]
        for key in kwargs:
            if key not in names:
                raise SequenceError(f"open_sequence: unknown option {key!r} (known: {', '.join(names)})")
        opts = cls(**kwargs)
        opts.validate()
        return opts

    def validate(self) -> None:
        if self.crop is None:
            self.crop = "center"
        if self.K is not None:
            self.K = as_K(self.K, "option K")
        self.distortion = as_distortion(self.distortion, "option distortion")
        if self.size is not None:
            try:
                w, h = (int(v) for v in self.size)
            except (TypeError, ValueError):
                raise SequenceError(f"option size: expected (W, H), got {self.size!r}") from None
            if w <= 0 or h <= 0:
                raise SequenceError(f"option size: expected positive (W, H), got {self.size!r}")
            try:
                self.size = check_image_size(w, h, "option size")
            except ValueError as exc:
                raise SequenceError(str(exc)) from None
        for name in ("depth_scale", "max_diff", "fov_deg", "fps", "gt_max_gap"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0):
                raise SequenceError(f"option {name}: expected a positive number, got {v!r}")
        if self.image_dtype not in ("uint8", "float32"):
            raise SequenceError(f"option image_dtype: expected 'uint8' or 'float32', got {self.image_dtype!r}")
        if not isinstance(self.stride, int) or self.stride < 1:
            raise SequenceError(f"option stride: expected an integer >= 1, got {self.stride!r}")
        if not isinstance(self.start, int) or self.start < 0:
            raise SequenceError(f"option start: expected an integer >= 0, got {self.start!r}")
        if self.end is not None and (not isinstance(self.end, int) or self.end <= self.start):
            raise SequenceError(f"option end: expected an integer > start ({self.start}), got {self.end!r}")
        if self.format is not None and self.format not in ("tum", "kitti", "folder", "video"):
            raise SequenceError(f"option format: expected tum, kitti, folder or video, got {self.format!r}")
        if self.kitti_camera is not None and self.kitti_camera not in (0, 1, 2, 3):
            raise SequenceError(f"option kitti_camera: expected 0, 1, 2 or 3, got {self.kitti_camera!r}")
        try:
            self.depth_invalid = tuple(float(v) for v in np.atleast_1d(self.depth_invalid))
        except (TypeError, ValueError):
            raise SequenceError(f"option depth_invalid: expected raw depth values, got {self.depth_invalid!r}") from None


# --- reading files -------------------------------------------------------------------------------


def _truncation(buf: bytes) -> str | None:
    """Why a JPEG or PNG file is cut short, from its end marker (None when complete or another format).
    Decoders print a warning and return the part they got, or a noisy failure, otherwise."""
    if buf[:2] == b"\xff\xd8":
        # EOI in the second half: an EXIF thumbnail's own EOI near the start does not count
        if b"\xff\xd9" not in buf[max(2, len(buf) // 2) - 2:]:
            return "truncated JPEG (no end-of-image marker)"
    elif buf[:8] == b"\x89PNG\r\n\x1a\n":
        if b"IEND" not in buf[-64:]:
            return "truncated PNG (no IEND chunk)"
    return None


def _decode(path: str, flags: int, what: str) -> np.ndarray:
    """Read and decode an image file; a missing, truncated or undecodable file is an
    ``UnreadableFrameError`` naming it (truncated files never reach the noisy decoder)."""
    try:
        with open(path, "rb") as f:
            buf = f.read()
    except FileNotFoundError:
        raise UnreadableFrameError(f"{path}: file not found") from None
    except OSError as exc:
        raise UnreadableFrameError(f"{path}: cannot read ({exc.strerror})") from None
    problem = _truncation(buf)
    if problem is not None:
        raise UnreadableFrameError(f"{path}: {problem}")
    img = cv2.imdecode(np.frombuffer(buf, np.uint8), flags) if buf else None
    if img is None:
        raise UnreadableFrameError(f"{path}: cannot decode {what} (corrupt or not an image)")
    return img


def read_rgb(path: str) -> np.ndarray:
    """Any image file -> (H, W, 3) RGB uint8; grayscale becomes 3 channels. EXIF rotation is
    ignored so every frame keeps the sensor's orientation (the one K describes)."""
    img = _decode(path, cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION, "image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_depth(path: str, depth_scale: float, invalid: tuple[float, ...] = ()) -> np.ndarray:
    """Depth file (16-bit PNG/TIFF, float image, or .npy) -> (H, W) float32 metres, 0 = invalid."""
    if path.endswith(".npy"):
        try:
            raw = np.load(path)
        except (OSError, ValueError) as exc:
            raise UnreadableFrameError(f"{path}: cannot read depth array ({exc})") from None
    else:
        raw = _decode(path, cv2.IMREAD_UNCHANGED, "depth image")
    if raw.ndim != 2:
        raise UnreadableFrameError(f"{path}: expected a single-channel depth image, got shape {raw.shape}")
    if raw.dtype in (np.uint8, np.int8, np.bool_):
        # 8 bits cannot hold depth (at 5000 per metre, 255 is 5 cm): a visualisation, not a depth map
        raise SequenceError(
            f"{path}: an 8-bit depth image; depth maps must be 16-bit (e.g. TUM: metres x 5000) or float "
            "(a colourised or normalised preview is not depth)"
        )
    depth = raw.astype(np.float32)
    bad = (raw == 0) if np.issubdtype(raw.dtype, np.unsignedinteger) else ~np.isfinite(depth) | (depth <= 0)
    for v in invalid:
        bad |= raw == v
    depth /= np.float32(depth_scale)  # division: 4000 / 5000 is exactly float32(0.8)
    depth[bad] = 0.0
    return depth


def read_mask(path: str) -> np.ndarray:
    return _decode(path, cv2.IMREAD_GRAYSCALE, "mask image") > 127


def read_ground_truth(path, times=None) -> Trajectory:
    """A TUM or KITTI ground-truth file. Real TUM files repeat a stamp now and then (fr2_desk):
    the first pose of each repeated stamp is kept, so interpolation has increasing times."""
    traj = read_trajectory(path, times, allow_duplicate_stamps=True)
    dup = np.flatnonzero(np.diff(traj.timestamps) == 0) + 1
    if len(dup):
        keep = np.setdiff1d(np.arange(len(traj)), dup)
        traj = traj[keep]
    return traj


def file_problem(path: str) -> str | None:
    """Why a listed file cannot be used, from one ``stat`` (None when it looks fine)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return "file not found"
    except OSError as exc:
        return f"cannot access ({exc.strerror})"
    if not os.path.isfile(path):
        return "not a file"
    if st.st_size == 0:
        return "empty file"
    return None


class FileImages:
    """Images as a list of files."""

    def __init__(self, paths: list[str]):
        self.paths = paths

    def __len__(self) -> int:
        return len(self.paths)

    def path(self, j: int) -> str:
        return self.paths[j]

    def frame_id(self, j: int) -> str:
        return Path(self.paths[j]).stem

    def problem(self, j: int) -> str | None:
        return file_problem(self.paths[j])

    def read(self, j: int) -> np.ndarray:
        return read_rgb(self.paths[j])

    def describe(self) -> dict:
        return {}


# --- what a format opener hands to build_sequence -----------------------------------------------


@dataclass
class SequenceIndex:
    format: str
    path: Path  # what was opened (folder or file)
    name: str
    timestamps: np.ndarray  # (N,) float64, strictly increasing
    images: object  # FileImages or video.VideoFrames
    sensor: Sensor
    depth_paths: list[str] | None = None
    mask_paths: list[str | None] | None = None  # None entries: that frame has no mask
    ground_truth: Trajectory | None = None
    gt_file: str | None = None
    info: dict = field(default_factory=dict)  # format-specific facts for describe()


def _select(n: int, opts: SequenceOptions) -> np.ndarray:
    return np.arange(n)[opts.start : opts.end : opts.stride]


def build_sequence(index: SequenceIndex, opts: SequenceOptions) -> "Sequence":
    n_total = len(index.timestamps)
    where = index.path
    if n_total == 0:
        raise SequenceError(f"{where}: the sequence has no frames")
    idx = _select(n_total, opts)
    if len(idx) == 0:
        raise SequenceError(f"{where}: no frames left after start={opts.start}, end={opts.end}, stride={opts.stride} ({n_total} frames)")

    # existence checks (cheap: one stat per file), before anything is decoded
    skipped: list[tuple[str, str]] = []
    keep = np.ones(len(idx), bool)
    for k, j in enumerate(idx):
        files = [(index.images.path(j), index.images.problem(j))]
        if index.depth_paths is not None:
            files.append((index.depth_paths[j], file_problem(index.depth_paths[j])))
        if index.mask_paths is not None and index.mask_paths[j] is not None:
            files.append((index.mask_paths[j], file_problem(index.mask_paths[j])))
        for p, problem in files:
            if problem is not None:
                keep[k] = False
                skipped.append((p, problem))
                break
    if skipped and not opts.skip_unreadable:
        p, problem = skipped[0]
        more = f" ({len(skipped)} of {len(idx)} frames have missing or empty files)" if len(skipped) > 1 else ""
        raise SequenceError(f"{p}: {problem}: listed by {where} but not readable{more}; pass skip_unreadable=True (--skip-unreadable) to drop such frames")
    idx = idx[keep]
    if len(idx) == 0:
        raise SequenceError(f"{where}: none of the {len(keep)} frames is readable (first problem: {skipped[0][0]}: {skipped[0][1]})")
    if skipped:
        warnings.warn(f"{where}: skipped {len(skipped)} unreadable frames (first: {skipped[0][0]}: {skipped[0][1]})", stacklevel=3)

    # sizes from the first readable frame
    first, rgb_size, depth_size = None, None, None
    for k, j in enumerate(idx):
        try:
            rgb = index.images.read(j)
            depth_size = None
            if index.depth_paths is not None:
                d = read_depth(index.depth_paths[j], index.sensor.depth_scale or 1.0)
                depth_size = (d.shape[1], d.shape[0])
            first, rgb_size = k, (rgb.shape[1], rgb.shape[0])
            break
        except UnreadableFrameError as exc:
            if not opts.skip_unreadable:
                raise
            skipped.append((str(exc).split(": ", 1)[0], str(exc).split(": ", 1)[-1]))
    if first is None:
        raise SequenceError(f"{where}: none of the frames could be decoded (first: {skipped[-1][0]})")
    idx = idx[first:]

    sensor = index.sensor
    if sensor.K is None:
        sensor.K = fov_K(rgb_size[0], rgb_size[1], sensor.fov_deg)
        sensor.K_source = f"guess: {sensor.fov_deg:g} deg horizontal field of view"
        sensor.guesses.append(f"intrinsics guessed from a {sensor.fov_deg:g} deg horizontal field of view")
        warn_guess(
            f"{where}: no intrinsics found (cam.txt, sequence.yaml, K=/--intrinsics); guessing a "
            f"{sensor.fov_deg:g} deg horizontal field of view: fx=fy={sensor.K[0, 0]:.1f}"
        )
    W, H = rgb_size
    cx, cy = sensor.K[0, 2], sensor.K[1, 2]
    if not (0 <= cx <= W and 0 <= cy <= H):
        raise SequenceError(
            f"{sensor.K_source}: principal point ({cx:g}, {cy:g}) lies outside the {W}x{H} image: "
            f"intrinsics for another resolution?"
        )
    transform = FrameTransform(
        sensor, rgb_size, depth_size, opts.size, opts.crop, opts.register_depth, opts.image_dtype
    )

    gt_poses = np.full((n_total, 4, 4), np.nan)
    if index.ground_truth is not None:
        gt = index.ground_truth
        gap = opts.gt_max_gap
        if gap is None:
            gap = max(0.1, 1.5 * float(np.median(np.diff(gt.timestamps)))) if len(gt) > 1 else 0.1
        if len(gt) >= 2:
            got, traj = gt.interpolate(index.timestamps, max_gap=gap)
        else:
            got = np.flatnonzero(np.isclose(index.timestamps, gt.timestamps[0], rtol=0, atol=1e-6))
            traj = Trajectory(index.timestamps[got], np.repeat(gt.T_world_cam, len(got), 0))
        gt_poses[got] = traj.T_world_cam
        if not np.isfinite(gt_poses[idx, 0, 0]).any():
            t = index.timestamps[idx]
            raise SequenceError(
                f"{index.gt_file}: ground truth (t = {gt.timestamps[0]:.3f} .. {gt.timestamps[-1]:.3f} s, "
                f"{len(gt)} poses) does not overlap the frames (t = {t[0]:.3f} .. {t[-1]:.3f} s)"
            )
        index.info["gt_max_gap_s"] = gap

    core = _Core(index=index, opts=opts, transform=transform, gt_poses=gt_poses, skipped=skipped)
    return Sequence(core, idx)


@dataclass
class _Core:
    """State shared by a sequence and its slices."""

    index: SequenceIndex
    opts: SequenceOptions
    transform: FrameTransform
    gt_poses: np.ndarray  # (N_total, 4, 4), NaN where no GT
    skipped: list


class Sequence:
    """Frames of one sequence, read lazily. Build with ``sequences.open_sequence``."""

    def __init__(self, core: _Core, idx: np.ndarray):
        self._core = core
        self._idx = np.asarray(idx, dtype=np.int64)

    # --- container protocol
    def __len__(self) -> int:
        return len(self._idx)

    def __getitem__(self, i):
        if isinstance(i, slice):
            view = copy.copy(self)
            view._idx = self._idx[i]
            return view
        if isinstance(i, (int, np.integer)):
            n = len(self)
            k = int(i) + n if i < 0 else int(i)
            if not 0 <= k < n:
                raise IndexError(f"frame index {i} out of range for a sequence of {n} frames")
            try:
                return self._load(k)
            except UnreadableFrameError as exc:
                if self._core.opts.skip_unreadable:
                    self._note_skipped(exc)
                raise
        raise TypeError(f"sequence indices must be integers or slices, not {type(i).__name__}")

    def __iter__(self) -> Iterator[Frame]:
        for k in range(len(self)):
            try:
                yield self._load(k)
            except UnreadableFrameError as exc:
                if not self._core.opts.skip_unreadable:
                    raise
                self._note_skipped(exc)
                warnings.warn(f"skipping unreadable frame: {exc}", stacklevel=2)

    def prefetch(self, threads: int = 2, ahead: int = 4) -> Iterator[Frame]:
        """Iterate like ``for f in seq`` while ``threads`` background threads decode up to ``ahead``
        frames in advance (OpenCV decoding releases the GIL), so reading overlaps the consumer's
        work. Same frames, same order, same handling of unreadable frames."""
        from collections import deque
        from concurrent.futures import ThreadPoolExecutor

        if threads < 1 or ahead < 1:
            raise ValueError(f"prefetch: threads and ahead must be >= 1, got {threads}, {ahead}")
        with ThreadPoolExecutor(max_workers=threads, thread_name_prefix="scvo-read") as pool:
            pending = deque()
            next_k = 0
            while next_k < len(self) or pending:
                while next_k < len(self) and len(pending) < ahead:
                    pending.append(pool.submit(self._load, next_k))
                    next_k += 1
                try:
                    frame = pending.popleft().result()
                except UnreadableFrameError as exc:
                    if not self._core.opts.skip_unreadable:
                        for fut in pending:
                            fut.cancel()
                        raise
                    self._note_skipped(exc)
                    warnings.warn(f"skipping unreadable frame: {exc}", stacklevel=2)
                    continue
                yield frame

    def _note_skipped(self, exc: Exception) -> None:
        path, _, reason = str(exc).partition(": ")
        if (path, reason) not in self._core.skipped:
            self._core.skipped.append((path, reason))

    def _load(self, k: int) -> Frame:
        core, j = self._core, int(self._idx[k])
        index, tf = core.index, core.transform
        rgb = index.images.read(j)
        if (rgb.shape[1], rgb.shape[0]) != tf.rgb_size:
            raise UnreadableFrameError(
                f"{index.images.path(j)}: image is {rgb.shape[1]}x{rgb.shape[0]}, the sequence's first frame is "
                f"{tf.rgb_size[0]}x{tf.rgb_size[1]}"
            )
        depth = mask = None
        if index.depth_paths is not None:
            raw = read_depth(index.depth_paths[j], index.sensor.depth_scale, index.sensor.depth_invalid)
            if (raw.shape[1], raw.shape[0]) != tf.depth_size:
                raise UnreadableFrameError(f"{index.depth_paths[j]}: depth is {raw.shape[1]}x{raw.shape[0]}, expected {tf.depth_size[0]}x{tf.depth_size[1]}")
            depth = tf.depth(raw)
        if index.mask_paths is not None and index.mask_paths[j] is not None:
            mask = tf.mask(read_mask(index.mask_paths[j]))
        T = core.gt_poses[j]
        return Frame(
            index=k,
            timestamp=float(index.timestamps[j]),
            image=tf.image(rgb),
            K=tf.K.copy(),
            depth=depth,
            T_world_cam=T.copy() if np.isfinite(T[0, 0]) else None,
            mask=mask,
            path=index.images.path(j),
        )

    def spread_images(self, n: int) -> np.ndarray:
        """(m, H, W, 3) uint8 RGB of m = min(n, len) frames spread evenly from the first to the last
        (e.g. what int8 quantisation calibrates on: ``vo.config.NetModeConfig.precision``)."""
        if int(n) < 1:
            raise ValueError(f"spread_images needs n >= 1, got {n!r}")
        idx = np.unique(np.linspace(0, len(self) - 1, min(int(n), len(self))).round().astype(int))
        return np.stack([self[int(i)].image for i in idx])

    # --- index data (no decoding)
    @property
    def timestamps(self) -> np.ndarray:
        return self._core.index.timestamps[self._idx].copy()

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsics of ``frame.image`` (output resolution)."""
        return self._core.transform.K.copy()

    @property
    def depth_K(self) -> np.ndarray | None:
        """Intrinsics of ``frame.depth``: equal to ``K`` unless depth is raw (register_depth=False)."""
        K = self._core.transform.depth_K
        return None if K is None else K.copy()

    @property
    def size(self) -> tuple[int, int]:
        """(W, H) of ``frame.image``."""
        return tuple(self._core.transform.size)

    @property
    def has_depth(self) -> bool:
        return self._core.index.depth_paths is not None

    @property
    def has_masks(self) -> bool:
        return self._core.index.mask_paths is not None

    @property
    def ground_truth(self) -> Trajectory | None:
        """The ground-truth file's trajectory (T_world_cam of the delivered camera), or None."""
        return self._core.index.ground_truth

    @property
    def gt_poses(self) -> np.ndarray:
        """(N, 4, 4) ground truth interpolated to each frame's timestamp; NaN where there is none."""
        return self._core.gt_poses[self._idx].copy()

    @property
    def name(self) -> str:
        return self._core.index.name

    @property
    def path(self) -> Path:
        return self._core.index.path

    @property
    def format(self) -> str:
        return self._core.index.format

    @property
    def skipped(self) -> list[tuple[str, str]]:
        """(path, reason) of frames dropped as unreadable (shared by all views of the sequence)."""
        return self._core.skipped

    @property
    def sensor(self) -> Sensor:
        return self._core.index.sensor

    @property
    def options(self) -> SequenceOptions:
        return self._core.opts

    def frame_id(self, i: int) -> str:
        """A stable key for frame i (the image file stem; ``frameNNNNNN`` for videos), for caches."""
        return self._core.index.images.frame_id(int(self._idx[i]))

    def image_path(self, i: int) -> str:
        return self._core.index.images.path(int(self._idx[i]))

    def depth_path(self, i: int) -> str | None:
        paths = self._core.index.depth_paths
        return None if paths is None else paths[int(self._idx[i])]

    def describe(self) -> dict:
        """Everything needed to reproduce how the sequence was read (JSON-able)."""
        core = self._core
        index, s = core.index, core.index.sensor
        t = self.timestamps
        gt_ok = np.isfinite(self.gt_poses[:, 0, 0])
        out = {
            "format": index.format,
            "path": str(index.path),
            "name": index.name,
            "frames": len(self),
            "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
            "selection": {"start": core.opts.start, "end": core.opts.end, "stride": core.opts.stride},
            "dataset_rule": s.dataset,
            **core.transform.describe(),
            "has_depth": self.has_depth,
            "depth_scale": s.depth_scale if self.has_depth else None,
            "depth_scale_source": s.depth_scale_source if self.has_depth else None,
            "depth_invalid": list(s.depth_invalid) if self.has_depth else None,
            "has_masks": self.has_masks,
            "image_dtype": core.opts.image_dtype,
            "ground_truth": None
            if index.ground_truth is None
            else {"file": index.gt_file, "poses": len(index.ground_truth), "frames_with_pose": int(gt_ok.sum())},
            "guesses": list(s.guesses),
            "skipped": [list(x) for x in core.skipped],
            **index.info,
            **index.images.describe(),
        }
        return jsonable(out)

    def __repr__(self) -> str:
        return (
            f"Sequence({self.format}, {str(self.path)!r}, {len(self)} frames, {self.size[0]}x{self.size[1]}, "
            f"depth={self.has_depth}, gt={self.ground_truth is not None})"
        )
