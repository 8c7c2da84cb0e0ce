"""SC-Depth's view-synthesis terms: photometric loss L_P and geometry consistency L_G in both
directions (target -> each reference and each reference -> target), with per-pixel minimum
reprojection, auto-masking, the validity mask and self-discovered-mask (M_s) weighting.

All 2R directions are stacked along the batch, so each step (back-projection, projection, one
``grid_sample`` of image and depth together, SSIM) is one batched call. Image-only work (SSIM moments
of the un-warped images, the identity errors for auto-masking) is done once per training step in
``prepare_images`` and shared by every depth scale.

Choices, where SC-Depth's code and Monodepth2 differ or could be better:
- Minimum reprojection is taken over the references for each *target* pixel only (Monodepth2's
  meaning). The released SC-Depth code stacks the tgt->ref and ref->tgt maps and takes a per-pixel
  minimum across them, mixing pixels of different images; here each reference's own pixels (the
  ref->tgt direction) have a single source and are kept as they are.
- References a pixel does not project into never win the minimum (so out-of-view is handled).
- Selection and auto-masking compare the full photometric error (L1 + SSIM), as Monodepth2 does; a
  pixel is kept if its best warped error is strictly lower than its best un-warped error.
- L_G uses the same pixels and the same chosen reference as L_P (as the released code does: auto-
  masked pixels are left out of L_G too); with ``use_automask=False`` that is exactly "every pixel
  that projects inside".
- M_s weighting uses (1 - D_diff) of the same direction, detached (it weights, it is not trained).
- Both means are pooled over every kept pixel of every direction; with no kept pixel they are 0.
- Validity is geometric (projects inside the other image, in front of its camera); the released
  code's extra test for black pixels (a zero-padding artefact there) is not needed.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from depth import geometry
from training.losses.automask import auto_mask
from training.losses.geometry_consistency import depth_inconsistency
from training.losses.min_reprojection import min_reprojection
from training.losses.photometric import photometric_error
from training.losses.ssim import Moments, local_moments


@dataclass
class ImageStack:
    """Per-step image data shared by all depth scales (see ``prepare_images``)."""

    images: torch.Tensor  # ((R+1)B, 3, H, W): target block, then one block per reference
    num_refs: int
    batch: int
    a_images: torch.Tensor  # (2R*B, 3, H, W): the image each direction synthesises
    a_moments: Moments
    identity_error: torch.Tensor | None  # (2R, B, 1, H, W) un-warped error, or None without auto-mask
    l1_weight: float
    ssim_window: int

    def blocks(self, x: torch.Tensor, order: list[int]) -> torch.Tensor:
        """Rearrange ((R+1)B, ...) image-ordered data into direction order (2R*B, ...)."""
        # index_select: one gather forward and one index_add backward (a cat of slices would
        # allocate and fill a full-size zero gradient per slice)
        rows = torch.tensor(order, device=x.device)[:, None] * self.batch + torch.arange(self.batch, device=x.device)
        return x.index_select(0, rows.flatten())

    @property
    def a_order(self) -> list[int]:  # direction d < R: target -> ref d; d >= R: ref (d - R) -> target
        r = self.num_refs
        return [0] * r + [1 + i for i in range(r)]

    @property
    def b_order(self) -> list[int]:
        r = self.num_refs
        return [1 + i for i in range(r)] + [0] * r


def prepare_images(
    tgt: torch.Tensor, refs: list[torch.Tensor], l1_weight: float, ssim_window: int, use_automask: bool
) -> ImageStack:
    r, b = len(refs), tgt.shape[0]
    images = torch.cat([tgt, *refs], 0)
    moments = local_moments(images, ssim_window)
    stack = ImageStack(images, r, b, images, moments, None, l1_weight, ssim_window)  # a_* filled below
    stack.a_images = stack.blocks(images, stack.a_order)
    stack.a_moments = Moments(stack.blocks(moments.mean, stack.a_order), stack.blocks(moments.var, stack.a_order), ssim_window)
    if use_automask:
        # the un-warped error of (tgt, ref) is symmetric: compute it once per reference, use it both ways
        refs_cat = images[b:]
        tgt_rep = tgt.repeat(r, 1, 1, 1)
        ident = photometric_error(
            tgt_rep, refs_cat, l1_weight, ssim_window,
            Moments(moments.mean[:b].repeat(r, 1, 1, 1), moments.var[:b].repeat(r, 1, 1, 1), ssim_window),
            Moments(moments.mean[b:], moments.var[b:], ssim_window),
        ).reshape(r, b, 1, *tgt.shape[-2:])
        stack.identity_error = torch.cat([ident, ident], 0)
    return stack


@dataclass
class PhotoGeometry:
    photo: torch.Tensor  # scalar L_P
    geometry: torch.Tensor  # scalar L_G
    self_discovered_mask: torch.Tensor  # (B, 1, H, W) detached M_s of the target, 1 where unseen
    points_tgt: torch.Tensor  # (B, 3, H, W) back-projected target points (for the normal terms)
    error_tgt: torch.Tensor  # (B, 1, H, W) detached photometric error of the target's kept pixels (0 elsewhere):
    #   the chosen reference's with min reprojection, else the mean over the kept references
    kept_tgt: torch.Tensor  # (B, 1, H, W) bool: the target pixel enters L_P (some reference kept it)
    valid_fraction: torch.Tensor  # share of candidate pixels kept (projects inside and auto-mask)
    inside_fraction: torch.Tensor  # share of target->ref pixels that project inside the reference


def photo_geometry_losses(
    images: ImageStack,
    K: torch.Tensor,
    depth_tgt: torch.Tensor,
    depth_refs: list[torch.Tensor],
    T_ref_tgt: list[torch.Tensor],
    T_tgt_ref: list[torch.Tensor],
    use_min_reprojection: bool = True,
    use_mask_weighting: bool = True,
) -> PhotoGeometry:
    """L_P and L_G for one depth scale (depths at the images' resolution)."""
    r, b = images.num_refs, images.batch
    h, w = depth_tgt.shape[-2:]
    Kb = (K if K.dim() == 3 else K[None]).expand(b, 3, 3)
    depth_all = torch.cat([depth_tgt, *depth_refs], 0)
    points_all = geometry.backproject(depth_all, Kb.repeat(r + 1, 1, 1))
    rep = geometry.reproject_points(
        images.blocks(points_all, images.a_order), torch.cat([*T_ref_tgt, *T_tgt_ref], 0), Kb.repeat(2 * r, 1, 1)
    )
    # image and depth of the other view in one grid_sample
    sampled = geometry.sample(images.blocks(torch.cat([images.images, depth_all], 1), images.b_order), rep.grid)
    warped, depth_sampled = sampled[:, :3], sampled[:, 3:]
    err = photometric_error(images.a_images, warped, images.l1_weight, images.ssim_window, images.a_moments)
    d_diff = depth_inconsistency(rep.depth_in_ref, depth_sampled)

    shape = (2 * r, b, 1, h, w)
    err, d_diff, inside = err.reshape(shape), d_diff.reshape(shape), rep.valid.reshape(shape) > 0.5
    ident = images.identity_error

    fwd = slice(0, r)
    if use_min_reprojection:
        sel = min_reprojection(err[fwd], inside[fwd])
        e_f, d_f, keep_f = sel.take(err[fwd])[None], sel.take(d_diff[fwd])[None], sel.valid[None]
        if ident is not None:
            keep_f = keep_f & auto_mask(e_f, ident[fwd].amin(0, keepdim=True))
    else:
        e_f, d_f, keep_f = err[fwd], d_diff[fwd], inside[fwd]
        if ident is not None:
            keep_f = keep_f & auto_mask(e_f, ident[fwd])
    bwd = slice(r, 2 * r)
    keep_b = inside[bwd] if ident is None else inside[bwd] & auto_mask(err[bwd], ident[bwd])

    e = torch.cat([e_f, err[bwd]], 0)
    d = torch.cat([d_f, d_diff[bwd]], 0)
    keep = torch.cat([keep_f, keep_b], 0).to(e.dtype)
    if use_mask_weighting:
        e = e * (1 - d).detach()
    # products, not torch.where: a NaN from the inputs must reach the loss, never be masked away
    count = keep.sum().clamp(min=1.0)
    photo = (e * keep).sum() / count
    geom = (d * keep).sum() / count

    with torch.no_grad():
        seen = inside[fwd].to(d_diff.dtype)
        n_seen = seen.sum(0)
        m_s = torch.where(n_seen > 0, (seen * (1 - d_diff[fwd])).sum(0) / n_seen.clamp(min=1), 1.0)
        n_fwd = e_f.shape[0]
        kept_f = keep[:n_fwd]
        n_kept = kept_f.sum(0)
        error_tgt = (e_f.detach() * kept_f).sum(0) / n_kept.clamp(min=1)
        valid_fraction = keep.mean()
        inside_fraction = seen.mean()
    return PhotoGeometry(photo, geom, m_s, points_all[:b], error_tgt, n_kept > 0, valid_fraction, inside_fraction)
