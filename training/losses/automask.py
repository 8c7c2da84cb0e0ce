"""Auto-masking (Monodepth2): keep a pixel only where warping explains it better than not warping.

A pixel whose un-warped (identity) error is already no larger than its warped error carries no
information about depth or motion: a static camera, a texture-less region, an object moving with
the camera. The comparison is strict, so identical frames (both errors 0) are ignored entirely.
"""

from __future__ import annotations

import torch


def auto_mask(warped_error: torch.Tensor, identity_error: torch.Tensor) -> torch.Tensor:
    """Bool mask, True where warped_error < identity_error (same shapes)."""
    if warped_error.shape != identity_error.shape:
        raise ValueError(
            f"error maps must match, got {tuple(warped_error.shape)} and {tuple(identity_error.shape)}"
        )
    return warped_error < identity_error
