"""Normal matching loss L_N (SC-DepthV3 LSR): L1 between normals of the predicted depth and of the
pseudo-depth, both from ``depth.geometry`` (back-project with K, cross product of neighbour
differences).

Averaged over pixels and the three components, as the released code does (``(n - n*).abs().mean()``;
the per-pixel L1 norm is 3x this). Normals are invariant to the pseudo-depth's unknown scale (not to
its shift). Pixels whose normal used an invalid pseudo-depth (<= 0 or not finite) are left out.
"""

from __future__ import annotations

import torch


def pseudo_depth_valid(pseudo_depth: torch.Tensor) -> torch.Tensor:
    """Bool mask of usable pseudo-depth values: finite and > 0."""
    return torch.isfinite(pseudo_depth) & (pseudo_depth > 0)


def normal_validity(valid: torch.Tensor) -> torch.Tensor:
    """Bool (B, 1, H, W): pixels whose ``depth_to_normals`` normal used only valid depths.

    Mirrors ``normals_from_points``: forward differences right and down, the last column/row reusing
    the previous difference.
    """
    vx = valid[..., :, 1:] & valid[..., :, :-1]
    vy = valid[..., 1:, :] & valid[..., :-1, :]
    vx = torch.cat([vx, vx[..., :, -1:]], dim=-1)
    vy = torch.cat([vy, vy[..., -1:, :]], dim=-2)
    return vx & vy


def normal_matching_loss(
    normals: torch.Tensor, pseudo_normals: torch.Tensor, valid: torch.Tensor | None = None
) -> torch.Tensor:
    """normals, pseudo_normals (B, 3, H, W) unit vectors; valid (B, 1, H, W) bool or None -> scalar."""
    if normals.shape != pseudo_normals.shape or normals.shape[1] != 3:
        raise ValueError(f"expected two (B, 3, H, W) normal maps, got {tuple(normals.shape)}, {tuple(pseudo_normals.shape)}")
    diff = (normals - pseudo_normals).abs()
    if valid is None:
        return diff.mean()
    diff = torch.where(valid, diff, 0.0)  # where, not *: NaN * 0 is NaN
    return diff.sum() / (3 * valid.sum()).clamp(min=1).to(diff.dtype)
