"""A plain folder of images, in natural sort order (``frame2`` before ``frame10``).

Intrinsics: option K > sequence.yaml > ``cam.txt`` in the folder > a field-of-view guess
(60° horizontal unless ``fov_deg``), announced with a ``GuessWarning``. Timestamps: ``times.txt``
(one per image) if present, else frame index / fps with fps from the option, sequence.yaml, or 30
(announced). Ground truth: the ``groundtruth=`` option or a ``groundtruth.txt`` in the folder.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sequences.base import IMAGE_EXTENSIONS, FileImages, SequenceIndex, SequenceOptions, read_ground_truth
from sequences.camera import resolve_sensor
from sequences.descriptor import SequenceDescriptor
from sequences.errors import SequenceError
from sequences.intrinsics import read_K_file, warn_guess
from sequences.kitti import list_images
from sequences.trajectory import _numeric_lines

DEFAULT_FPS = 30.0


def has_images(folder: Path) -> bool:
    return any(p.suffix.lower() in IMAGE_EXTENSIONS for p in folder.iterdir())


def frame_times(n: int, root: Path, desc: SequenceDescriptor, opts: SequenceOptions, native_fps: float | None = None):
    """(timestamps, source, guesses) for n frames: times.txt > fps option > descriptor > native > 30 Hz."""
    times_file = root / (desc.times or "times.txt")
    if opts.fps is None and times_file.exists() and times_file.is_file():
        linenos, rows = _numeric_lines(times_file, (1,))
        t = rows[:, 0]
        if len(t) != n:
            raise SequenceError(f"{times_file}: {len(t)} timestamps for {n} frames")
        bad = np.flatnonzero(np.diff(t) <= 0)
        if len(bad):
            k = bad[0] + 1
            raise SequenceError(f"{times_file}:{linenos[k]}: timestamp {t[k]} is not after the previous one ({t[k - 1]})")
        return t, str(times_file), []
    for fps, source in ((opts.fps, "option fps"), (desc.fps, f"{desc.path}: fps"), (native_fps, "video frame rate")):
        if fps:
            return np.arange(n) / fps, f"{source} ({fps:g} Hz)", []
    warn_guess(f"{root}: no timestamps or frame rate given; assuming {DEFAULT_FPS:g} Hz")
    return np.arange(n) / DEFAULT_FPS, f"guess ({DEFAULT_FPS:g} Hz)", [f"timestamps assume {DEFAULT_FPS:g} Hz"]


def open_folder(root: Path, desc: SequenceDescriptor, opts: SequenceOptions) -> SequenceIndex:
    image_dir = root / desc.rgb if desc.rgb else root
    if not image_dir.is_dir():
        raise SequenceError(f"{image_dir}: image folder not found (named by {desc.path})")
    images = list_images(image_dir)
    if not images:
        raise SequenceError(f"{image_dir}: no images ({', '.join(IMAGE_EXTENSIONS)}) in the folder (an empty sequence)")
    timestamps, t_source, guesses = frame_times(len(images), root, desc, opts)
    cam_txt = root / "cam.txt"
    folder_K = [("cam.txt", read_K_file(cam_txt) if cam_txt.exists() else None)]
    sensor = resolve_sensor(opts, desc, None, folder_K, has_depth=False)
    sensor.guesses += guesses
    gt_file = Path(opts.groundtruth) if opts.groundtruth else (root / desc.groundtruth if desc.groundtruth else root / "groundtruth.txt")
    gt = None
    if gt_file.exists():
        gt = read_ground_truth(gt_file, timestamps)
    elif opts.groundtruth or desc.groundtruth:
        raise SequenceError(f"{gt_file}: ground-truth file not found")
    return SequenceIndex(
        format="folder", path=root, name=desc.name or root.name, timestamps=timestamps,
        images=FileImages([str(p) for p in images]), sensor=sensor,
        ground_truth=gt, gt_file=str(gt_file) if gt is not None else None,
        info={"image_dir": str(image_dir), "timestamps_source": t_source},
    )
