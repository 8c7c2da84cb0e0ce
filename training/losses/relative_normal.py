"""Edge-aware relative normal loss L_ERN (SC-DepthV3 LSR): mean |n_A . n_B - n*_A . n*_B| over
edge-guided point pairs (``sampling.edge_guided_pairs``), predicted normals n vs pseudo-depth normals
n*. Compares the *relative* orientation of nearby surfaces, so it is invariant to the pseudo-depth's
scale and to a common rotation. The released code takes |n_A . n_B|; both normal maps here come from
``depth.geometry`` and face the camera, so the signed dot product is kept (method.md's formula).
"""

from __future__ import annotations

import torch

from training.losses.sampling import PointPairs, gather_pixels


def relative_normal_loss(
    normals: torch.Tensor, pseudo_normals: torch.Tensor, pairs: PointPairs, valid: torch.Tensor | None = None
) -> torch.Tensor:
    """normals, pseudo_normals (B, 3, H, W); pairs of flat indices; valid (B, 1, H, W) bool marks pixels
    whose pseudo normal is usable (pairs touching an invalid pixel are dropped) -> scalar."""
    if normals.shape != pseudo_normals.shape or normals.shape[1] != 3:
        raise ValueError(f"expected two (B, 3, H, W) normal maps, got {tuple(normals.shape)}, {tuple(pseudo_normals.shape)}")
    dot = (gather_pixels(normals, pairs.idx0) * gather_pixels(normals, pairs.idx1)).sum(1)
    dot_star = (gather_pixels(pseudo_normals, pairs.idx0) * gather_pixels(pseudo_normals, pairs.idx1)).sum(1)
    use = torch.ones_like(dot, dtype=torch.bool) if pairs.valid is None else pairs.valid
    if valid is not None:
        use = use & gather_pixels(valid, pairs.idx0)[:, 0] & gather_pixels(valid, pairs.idx1)[:, 0]
    err = torch.where(use, (dot - dot_star).abs(), 0.0)
    return err.sum() / use.sum().clamp(min=1).to(err.dtype)
