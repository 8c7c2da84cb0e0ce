"""Per-pixel minimum reprojection over several reference views (Monodepth2).

For each target pixel, the reference that reprojects best (lowest photometric error among the
references it projects into) is chosen, so a pixel occluded or out of view in one reference is
explained by another. The same choice selects the geometry-consistency term, as SC-Depth does.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class Selection:
    index: torch.Tensor  # (B, 1, H, W) long: the chosen reference per pixel
    valid: torch.Tensor  # (B, 1, H, W) bool: at least one reference was a candidate

    def take(self, stacked: torch.Tensor) -> torch.Tensor:
        """Pick from per-reference maps (R, B, C, H, W) -> (B, C, H, W)."""
        idx = self.index.unsqueeze(0).expand(1, *stacked.shape[1:])
        return stacked.gather(0, idx).squeeze(0)


def min_reprojection(errors: torch.Tensor, candidate: torch.Tensor) -> Selection:
    """errors (R, B, 1, H, W), candidate (R, B, 1, H, W) bool (e.g. projects inside the reference).

    Non-candidates never win; a pixel with no candidate keeps index 0 and ``valid`` False.
    """
    if errors.dim() != 5 or candidate.shape != errors.shape:
        raise ValueError(
            f"expected errors and candidate masks (R, B, 1, H, W), got {tuple(errors.shape)} and "
            f"{tuple(candidate.shape)}"
        )
    masked = torch.where(candidate, errors.detach(), float("inf"))
    # running minimum over the few references: much faster on CPU than argmin over a leading dim of 2-4
    best, index = masked[0], torch.zeros(masked.shape[1:], dtype=torch.long, device=errors.device)
    for r in range(1, masked.shape[0]):
        better = masked[r] < best
        best = torch.where(better, masked[r], best)
        index = torch.where(better, r, index)
    return Selection(index, candidate.any(0))
