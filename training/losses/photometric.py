"""Per-pixel photometric error: l1_weight * |a - b| + (1 - l1_weight) * (1 - SSIM(a, b)) / 2.

Averaged over channels; lambda = 0.15 on the L1 part (method.md). The SSIM part is clamped to
[0, 1] as in SC-Depth (SSIM can leave [-1, 1] by float rounding in flat regions).
"""

from __future__ import annotations

import torch

from training.losses.ssim import Moments, ssim_map

L1_WEIGHT = 0.15


def photometric_error(
    a: torch.Tensor,
    b: torch.Tensor,
    l1_weight: float = L1_WEIGHT,
    ssim_window: int = 3,
    a_moments: Moments | None = None,
    b_moments: Moments | None = None,
) -> torch.Tensor:
    """Images a, b (B, C, H, W) in [0, 1] -> error map (B, 1, H, W); 0 where a == b."""
    if not 0.0 <= l1_weight <= 1.0:
        raise ValueError(f"l1_weight must be in [0, 1], got {l1_weight}")
    l1 = (a - b).abs()
    if l1_weight == 1.0:
        return l1.mean(1, keepdim=True)
    dssim = ((1 - ssim_map(a, b, ssim_window, a_moments, b_moments)) / 2).clamp(0, 1)
    return (l1_weight * l1 + (1 - l1_weight) * dssim).mean(1, keepdim=True)
