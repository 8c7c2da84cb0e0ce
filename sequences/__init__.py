"""Reading real sequences: TUM RGB-D / BONN / 7-Scenes layouts, KITTI odometry, image folders and
videos, behind one call, ``open_sequence(path, **options)``; trajectories in TUM/KITTI format.

Kept cheap to import (numpy, OpenCV, SciPy; no torch or open3d), and lazy: the names below are
loaded on first use, so that ``sequences.evaluation`` (``scvo eval``) does not pay for OpenCV and
the readers it never calls.
"""

from __future__ import annotations

import importlib

_WHERE = {
    "Sequence": "sequences.base",
    "SequenceOptions": "sequences.base",
    "UnreadableFrameError": "sequences.base",
    "SequenceError": "sequences.errors",
    "Frame": "sequences.frame",
    "GuessWarning": "sequences.intrinsics",
    "detect_format": "sequences.open",
    "open_sequence": "sequences.open",
    "Trajectory": "sequences.trajectory",
    "TumTrajectoryWriter": "sequences.trajectory",
    "associate_timestamps": "sequences.trajectory",
    "read_kitti_trajectory": "sequences.trajectory",
    "read_trajectory": "sequences.trajectory",
    "read_tum_trajectory": "sequences.trajectory",
    "write_tum_trajectory": "sequences.trajectory",
}

__all__ = list(_WHERE)


def __getattr__(name: str):
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'sequences' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(_WHERE))
