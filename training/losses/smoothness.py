"""Edge-aware smoothness (SC-Depth V1 baseline; replaced by normal matching in V3).

L_S = mean_p (e^{-|grad I(p)|} * |grad D(p)|)^2 (method.md's formula, squared; ``squared=False`` gives
the unsquared form of the released SC-Depth/Monodepth2 code), summed over the x and y directions.
|grad I| is the absolute finite difference averaged over the colour channels. D is the depth divided
by its per-image mean first, as in the released code: without it the loss is not scale invariant and
training can lower it by shrinking the whole depth map.
"""

from __future__ import annotations

import torch


def image_gradients(img: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Channel-mean |I(u+1) - I(u)| (B, 1, H, W-1) and |I(v+1) - I(v)| (B, 1, H-1, W)."""
    gx = (img[..., :, 1:] - img[..., :, :-1]).abs().mean(1, keepdim=True)
    gy = (img[..., 1:, :] - img[..., :-1, :]).abs().mean(1, keepdim=True)
    return gx, gy


def edge_aware_smoothness(
    depth: torch.Tensor,
    img: torch.Tensor,
    squared: bool = True,
    img_gradients: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> torch.Tensor:
    """depth (B, 1, H, W), img (B, C, H, W) -> scalar L_S (0 for a constant depth)."""
    if depth.dim() != 4 or depth.shape[1] != 1 or img.shape[-2:] != depth.shape[-2:]:
        raise ValueError(f"expected depth (B, 1, H, W) and an image of its size, got {tuple(depth.shape)}, {tuple(img.shape)}")
    gx_img, gy_img = image_gradients(img) if img_gradients is None else img_gradients
    d = depth / (depth.mean(dim=(2, 3), keepdim=True) + 1e-7)
    gx = (d[..., :, 1:] - d[..., :, :-1]).abs() * torch.exp(-gx_img)
    gy = (d[..., 1:, :] - d[..., :-1, :]).abs() * torch.exp(-gy_img)
    if squared:
        gx, gy = gx * gx, gy * gy
    return gx.mean() + gy.mean()
