"""Rigid-transform builders for tests and benches (numpy, 4x4), independent of the library's own.

On sys.path for tests through pytest's ``pythonpath = ["tests"]`` (pyproject); benches import
``tests.se3_helpers`` with the repository root on sys.path.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def se3(rotvec=(0.0, 0.0, 0.0), t=(0.0, 0.0, 0.0)) -> np.ndarray:
    """4x4 [R | t] with R = exp(rotvec), rotvec an axis-angle vector in radians."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.asarray(rotvec, dtype=np.float64)).as_matrix()
    T[:3, 3] = t
    return T


def se3_deg(rotvec_deg=(0.0, 0.0, 0.0), t=(0.0, 0.0, 0.0)) -> np.ndarray:
    """``se3`` with the axis-angle vector in degrees."""
    return se3(np.radians(np.asarray(rotvec_deg, dtype=np.float64)), t)


def inv(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform: [R^T | -R^T t]."""
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out
