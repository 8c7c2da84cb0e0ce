"""Geometry consistency (SC-Depth): D_diff = |D_ab - D'_b| / (D_ab + D'_b) and M_s = 1 - D_diff.

D_ab is the depth of a's points after moving them into b's frame, D'_b is b's predicted depth
sampled where they project. D_diff is in [0, 1] for positive depths: 0 where the two views agree,
near 1 where they disagree (moving objects, occlusions), which is why M_s = 1 - D_diff is the
"self-discovered mask".
"""

from __future__ import annotations

import torch

_MIN_DEPTH = 1e-3  # points behind the camera are masked by the caller; clamping keeps them finite


def depth_inconsistency(depth_projected: torch.Tensor, depth_sampled: torch.Tensor) -> torch.Tensor:
    """D_diff (same shape as the inputs) in [0, 1]."""
    if depth_projected.shape != depth_sampled.shape:
        raise ValueError(
            f"depth maps must match, got {tuple(depth_projected.shape)} and {tuple(depth_sampled.shape)}"
        )
    a = depth_projected.clamp(min=_MIN_DEPTH)
    b = depth_sampled.clamp(min=0.0)
    return (a - b).abs() / (a + b)


def self_discovered_mask(d_diff: torch.Tensor) -> torch.Tensor:
    """M_s = 1 - D_diff: low where multi-view geometry is inconsistent."""
    return 1.0 - d_diff


def geometry_consistency_loss(d_diff: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """L_G: mean of D_diff over valid pixels (0 when none is valid)."""
    valid = valid.to(d_diff.dtype)
    return (d_diff * valid).sum() / valid.sum().clamp(min=1.0)
