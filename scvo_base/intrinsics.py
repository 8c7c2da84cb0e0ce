"""The resize rule for camera intrinsics, shared by ``sequences`` (numpy) and ``depth`` (torch).

Pixel convention: integer coordinates are pixel *centres*; resizing by (sx, sy) maps
u -> (u + 0.5)·sx − 0.5 (as ``cv2.resize`` and ``interpolate(align_corners=False)`` do), so
fx' = fx·sx, skew' = skew·sx, cx' = (cx + 0.5)·sx − 0.5 (and likewise for y).
"""

from __future__ import annotations

import numpy as np

__all__ = ["scale_intrinsics"]


def scale_intrinsics(K, sx: float, sy: float):
    """K for an image resized by (sx, sy) with pixel centres aligned: u' = (u + 0.5)·sx − 0.5.

    ``K`` is (3, 3) or (..., 3, 3): a torch tensor gives a tensor of its dtype and device, a
    floating numpy array keeps its dtype, anything else (ints, nested lists) becomes float64.
    """
    if hasattr(K, "clone"):  # a torch tensor (torch is not imported here)
        K2 = K.clone()
    else:
        K = np.asarray(K)
        K2 = np.array(K, dtype=K.dtype if np.issubdtype(K.dtype, np.floating) else np.float64, copy=True)
    K2[..., 0, 0] = K[..., 0, 0] * sx
    K2[..., 0, 1] = K[..., 0, 1] * sx
    K2[..., 0, 2] = (K[..., 0, 2] + 0.5) * sx - 0.5
    K2[..., 1, 1] = K[..., 1, 1] * sy
    K2[..., 1, 2] = (K[..., 1, 2] + 0.5) * sy - 0.5
    return K2
