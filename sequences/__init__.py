"""Reading real sequences: TUM RGB-D / BONN / 7-Scenes layouts, KITTI odometry, image folders and
videos, behind one call, ``open_sequence(path, **options)``; trajectories in TUM/KITTI format.

Kept cheap to import (numpy, OpenCV, SciPy; no torch or open3d).
"""

from sequences.base import Sequence, SequenceOptions, UnreadableFrameError
from sequences.errors import SequenceError
from sequences.frame import Frame
from sequences.intrinsics import GuessWarning
from sequences.open import detect_format, open_sequence
from sequences.trajectory import (
    Trajectory,
    TumTrajectoryWriter,
    associate_timestamps,
    read_kitti_trajectory,
    read_trajectory,
    read_tum_trajectory,
    write_tum_trajectory,
)

__all__ = [
    "open_sequence",
    "detect_format",
    "Sequence",
    "SequenceOptions",
    "Frame",
    "SequenceError",
    "UnreadableFrameError",
    "GuessWarning",
    "Trajectory",
    "read_trajectory",
    "read_tum_trajectory",
    "read_kitti_trajectory",
    "write_tum_trajectory",
    "TumTrajectoryWriter",
    "associate_timestamps",
]
