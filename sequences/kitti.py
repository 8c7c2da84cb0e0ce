"""KITTI odometry layout: ``image_0/`` (gray, left) or ``image_2/`` (colour, left), ``calib.txt``,
``times.txt``, and ground truth from ``poses.txt`` in the folder, ``../poses/NN.txt`` or
``../../poses/NN.txt`` (KITTI's ``dataset/sequences/NN`` next to ``dataset/poses/NN.txt``), or the
``groundtruth=`` option.

KITTI poses are those of camera 0. When another camera's images are read (image_2 by default if
present), the ground truth is moved to that camera with the rectified baseline from ``calib.txt``:
P_c = K [I | t_c] means x_c = x_0 + t_c, so T_world_c = T_world_0 · T_0_c with T_0_c = [I | −t_c].
Grayscale images become 3 channels.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from sequences.base import IMAGE_EXTENSIONS, FileImages, SequenceIndex, SequenceOptions, read_ground_truth
from sequences.camera import resolve_sensor
from sequences.descriptor import SequenceDescriptor
from sequences.errors import SequenceError
from sequences.intrinsics import kitti_camera_from_P, read_K_file, read_kitti_calib, warn_guess
from sequences.trajectory import Trajectory, _numeric_lines

KITTI_FPS = 10.0  # nominal rate, used only when times.txt is missing


def natural_key(name: str):
    """Sort key that orders 'frame2' before 'frame10'."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def list_images(folder: Path) -> list[Path]:
    files = [p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file()]
    return sorted(files, key=lambda p: natural_key(p.name))


def is_kitti_folder(root: Path) -> bool:
    return any((root / f"image_{c}").is_dir() for c in (0, 1, 2, 3))


def open_kitti(root: Path, desc: SequenceDescriptor, opts: SequenceOptions) -> SequenceIndex:
    cam = opts.kitti_camera
    if cam is None:
        cam = 2 if (root / "image_2").is_dir() else 0 if (root / "image_0").is_dir() else None
        if cam is None:
            cam = next(c for c in (1, 3) if (root / f"image_{c}").is_dir())
    image_dir = root / f"image_{cam}"
    if not image_dir.is_dir():
        raise SequenceError(f"{image_dir}: folder not found (kitti_camera={cam})")
    images = list_images(image_dir)
    if not images:
        raise SequenceError(f"{image_dir}: no images ({', '.join(IMAGE_EXTENSIONS)}) in the folder (an empty sequence)")
    info: dict = {"image_dir": str(image_dir), "kitti_camera": cam}

    times_file = root / (desc.times or "times.txt")
    guesses = []
    if times_file.exists():
        linenos, rows = _numeric_lines(times_file, (1,))
        timestamps = rows[:, 0]
        if len(timestamps) != len(images):
            raise SequenceError(f"{times_file}: {len(timestamps)} timestamps for {len(images)} images in {image_dir}")
        bad = np.flatnonzero(np.diff(timestamps) <= 0)
        if len(bad):
            k = bad[0] + 1
            raise SequenceError(f"{times_file}:{linenos[k]}: timestamp {timestamps[k]} is not after the previous one ({timestamps[k - 1]})")
        info["times"] = str(times_file)
    else:
        fps = opts.fps or desc.fps or KITTI_FPS
        if opts.fps is None and desc.fps is None:
            guesses.append(f"no times.txt: timestamps from {fps:g} Hz")
            warn_guess(f"{root}: no times.txt; timestamps assume {fps:g} Hz")
        timestamps = np.arange(len(images)) / fps

    calib_file = root / "calib.txt"
    folder_K, T_cam_cam0 = [], np.eye(4)
    if (root / "cam.txt").exists():
        folder_K.append(("cam.txt", read_K_file(root / "cam.txt")))
    if calib_file.exists():
        P = read_kitti_calib(calib_file)
        key = f"P{cam}"
        if key not in P:
            raise SequenceError(f"{calib_file}: no {key} line for image_{cam}")
        K, T_cam_cam0 = kitti_camera_from_P(P[key])
        folder_K.insert(0, (f"{calib_file} {key}", K))
    sensor = resolve_sensor(opts, desc, None, folder_K, has_depth=False)
    sensor.guesses += guesses

    gt, gt_file = None, None
    candidates = []
    if opts.groundtruth is not None:
        candidates = [Path(opts.groundtruth)]
        if not candidates[0].exists():
            raise SequenceError(f"{candidates[0]}: ground-truth file not found (option groundtruth)")
    elif desc.has("groundtruth"):
        candidates = [root / desc.groundtruth] if desc.groundtruth else []
    else:
        candidates = [root / "poses.txt", root.parent / "poses" / f"{root.name}.txt", root.parent.parent / "poses" / f"{root.name}.txt"]
    for c in candidates:
        if c.exists():
            cam0 = read_ground_truth(c, timestamps)
            if np.allclose(T_cam_cam0, np.eye(4)):
                gt = cam0
            else:  # move camera-0 poses to the camera whose images we read
                T_cam0_cam = np.linalg.inv(T_cam_cam0)
                gt = Trajectory(cam0.timestamps, cam0.T_world_cam @ T_cam0_cam)
                info["gt_camera_offset"] = f"T_world_cam{cam} = T_world_cam0 . T_cam0_cam{cam} (calib.txt)"
            gt_file = str(c)
            break
        if opts.groundtruth is not None or desc.has("groundtruth"):
            raise SequenceError(f"{c}: ground-truth file not found")
    return SequenceIndex(
        format="kitti", path=root, name=desc.name or root.name, timestamps=timestamps,
        images=FileImages([str(p) for p in images]), sensor=sensor, ground_truth=gt, gt_file=gt_file, info=info,
    )
