"""The SC-Depth V1 / SC-DepthV3 training objective with the paper's ablation switches.

V3:  L = 1 L_P + 0.5 L_G + 0.1 L_N + 0.1 L_CDR + 0.1 L_ERN
V1:  L = 1 L_P + 0.5 L_G + 0.1 L_S
(method.md; the released configs weight L_G 0.1 — every weight is configurable, defaults are the
paper's.) ``LossConfig`` is the one source of defaults; ``active_terms`` says which terms a config
trains, and ``compute_objective`` evaluates them for one batch.

Ablation switches (paper's DDAD ablation table -> LossConfig):
- pure SC-Depth V1 baseline: ``mode="v1"`` (the V3 switches below are then ignored)
- no DRR: ``drr=False`` (no ranking loss)
- no LSR: ``lsr=False`` (no L_N, no L_ERN; the baseline's smoothness comes back)
- LSR with edge-aware smoothness instead of L_N: ``lsr_smoothness_instead_of_normal=True``
- DRR with random instead of dynamic-focused sampling: ``drr_random_sampling=True``
- DRR with the old ranking loss (tau 0.03, squared term for l = 0): ``old_ranking_loss=True``

Multi-scale depth (``num_scales``): SC-DepthV3's released code trains on the full-resolution output
only, so the default is 1. With k > 1, the first k depth scales are each upsampled (bilinear) to the
image resolution, Monodepth2-style, and L_P / L_G are averaged over them; the regularisers (L_S, L_N,
L_CDR, L_ERN) always use the full-resolution depth.

Pseudo-depth must be depth-like (larger = farther) and positive; values <= 0 or non-finite mark
pixels the V3 terms leave out.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import torch
import torch.nn.functional as F

from depth import geometry
from training.losses.normals import normal_matching_loss, normal_validity, pseudo_depth_valid
from training.losses.photo_geometry import PhotoGeometry, photo_geometry_losses, prepare_images
from training.losses.ranking import confident_ranking_loss, old_ranking_loss
from training.losses.relative_normal import relative_normal_loss
from training.losses.sampling import (
    dynamic_count,
    dynamic_focused_pairs,
    edge_guided_pairs,
    gather_pixels,
    random_pairs,
)
from training.losses.smoothness import edge_aware_smoothness

TERMS = ("photo", "geometry", "smooth", "normal", "ranking", "relative_normal")


@dataclass
class LossConfig:
    mode: Literal["v3", "v1"] = "v3"
    # weights of the terms (paper)
    photo_weight: float = 1.0
    geometry_weight: float = 0.5
    smooth_weight: float = 0.1
    normal_weight: float = 0.1
    ranking_weight: float = 0.1
    relative_normal_weight: float = 0.1
    # photometric / geometry terms
    photo_l1_weight: float = 0.15  # lambda on L1; (1 - lambda) on (1 - SSIM) / 2
    ssim_window: int = 3  # box window of the SSIM (SC-Depth: 3; sc_depth_pl uses 7)
    use_automask: bool = True
    use_min_reprojection: bool = True
    use_mask_weighting: bool = True  # weight L_P by the self-discovered mask M_s
    num_scales: int = 1  # depth scales used by L_P / L_G (see module docstring)
    smooth_squared: bool = True  # method.md's (.)^2; False = the released code's |.|
    # ablation switches (mode "v3" only)
    drr: bool = True
    lsr: bool = True
    lsr_smoothness_instead_of_normal: bool = False
    drr_random_sampling: bool = False
    old_ranking_loss: bool = False
    # dynamic region refinement
    dynamic_ratio: float = 0.2  # lowest share of M_s that counts as dynamic
    ranking_tau: float = 0.15
    old_ranking_tau: float = 0.03
    ranking_dynamic_pairs: int | None = None  # per image; None = every dynamic pixel once (released code)
    ranking_global_ratio: float = 0.1  # global random pairs per image, as a share of its pixels
    # "none" (paper): the log-loss sees raw network depth, so its pull depends on the network's free
    # depth scale (about 0.2 at initialisation, where the loss is nearly flat relative to L_P);
    # "mean": each image's depth is divided by its mean first, which makes L_R scale-invariant
    ranking_depth_normalisation: Literal["none", "mean"] = "none"
    # edge-aware relative normal loss
    ern_num_anchors: int = 10000  # edge anchors per image; 3 pairs each
    ern_min_distance: int = 3  # px, at the training resolution
    ern_max_distance: int = 19
    ern_edge_threshold: float = 0.1  # share of the image's strongest Sobel magnitude
    # evaluate switched-off terms too (no gradient) so ablation runs log comparable numbers
    monitor_inactive_terms: bool = True

    def __post_init__(self):
        if self.mode not in ("v3", "v1"):
            raise ValueError(f"loss mode must be 'v3' or 'v1', got {self.mode!r}")
        for name in TERMS:
            if getattr(self, f"{name}_weight") < 0:
                raise ValueError(f"{name}_weight must be >= 0, got {getattr(self, f'{name}_weight')}")
        checks = [
            (0.0 <= self.photo_l1_weight <= 1.0, "photo_l1_weight must be in [0, 1]"),
            (self.ssim_window >= 1 and self.ssim_window % 2 == 1, "ssim_window must be a positive odd integer"),
            (self.num_scales >= 1, "num_scales must be >= 1"),
            (0.0 < self.dynamic_ratio < 1.0, "dynamic_ratio must be in (0, 1)"),
            (self.ranking_tau > 0 and self.old_ranking_tau > 0, "ranking taus must be > 0"),
            (self.ranking_dynamic_pairs is None or self.ranking_dynamic_pairs >= 1, "ranking_dynamic_pairs must be >= 1 or null"),
            (0.0 <= self.ranking_global_ratio <= 1.0, "ranking_global_ratio must be in [0, 1]"),
            (self.ranking_depth_normalisation in ("none", "mean"), "ranking_depth_normalisation must be 'none' or 'mean'"),
            (self.ern_num_anchors >= 1, "ern_num_anchors must be >= 1"),
            (1 <= self.ern_min_distance <= self.ern_max_distance, "need 1 <= ern_min_distance <= ern_max_distance"),
            (0.0 < self.ern_edge_threshold <= 1.0, "ern_edge_threshold must be in (0, 1]"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ValueError(f"LossConfig: {msg}")


def active_terms(cfg: LossConfig) -> dict[str, bool]:
    """Which terms ``cfg`` trains (their weight may still be 0)."""
    if cfg.mode == "v1":
        return {"photo": True, "geometry": True, "smooth": True, "normal": False, "ranking": False, "relative_normal": False}
    smooth_instead = cfg.lsr and cfg.lsr_smoothness_instead_of_normal
    return {
        "photo": True,
        "geometry": True,
        "smooth": (not cfg.lsr) or smooth_instead,
        "normal": cfg.lsr and not smooth_instead,
        "ranking": cfg.drr,
        "relative_normal": cfg.lsr,
    }


@dataclass
class ObjectiveOutput:
    total: torch.Tensor  # scalar: sum of weight * term over the active terms
    terms: dict[str, torch.Tensor]  # every term of TERMS (inactive ones without gradient, or 0 if not computable)
    active: dict[str, bool]
    self_discovered_mask: torch.Tensor  # (B, 1, H, W) M_s of the target (full resolution), detached
    diagnostics: dict[str, torch.Tensor] = field(default_factory=dict)  # valid/inside pixel shares


def _as_scales(x, what: str) -> list[torch.Tensor]:
    scales = [x] if isinstance(x, torch.Tensor) else list(x)
    if not scales:
        raise ValueError(f"{what}: expected a depth tensor or a non-empty list of per-scale depths")
    for i, d in enumerate(scales):
        if not isinstance(d, torch.Tensor) or d.dim() != 4 or d.shape[1] != 1:
            raise ValueError(f"{what}[{i}]: expected a (B, 1, h, w) depth tensor, got {getattr(d, 'shape', type(d))}")
    return scales


def _check_inputs(tgt, refs, K, depth_tgt, depth_refs, T_ref_tgt, T_tgt_ref, pseudo, num_scales):
    if tgt.dim() != 4 or tgt.shape[1] != 3:
        raise ValueError(f"tgt must be (B, 3, H, W), got {tuple(tgt.shape)}")
    b, _, h, w = tgt.shape
    if not refs:
        raise ValueError("refs: at least one reference image is needed")
    for i, r in enumerate(refs):
        if r.shape != tgt.shape:
            raise ValueError(f"refs[{i}] has shape {tuple(r.shape)}, expected the target's {tuple(tgt.shape)}")
    if K.shape not in ((3, 3), (1, 3, 3), (b, 3, 3)):
        raise ValueError(f"K must be (3, 3) or (B, 3, 3) with B = {b}, got {tuple(K.shape)}")
    for name, lst in (("depth_refs", depth_refs), ("T_ref_tgt", T_ref_tgt), ("T_tgt_ref", T_tgt_ref)):
        if len(lst) != len(refs):
            raise ValueError(f"{name}: expected one entry per reference ({len(refs)}), got {len(lst)}")
    for name, lst in (("T_ref_tgt", T_ref_tgt), ("T_tgt_ref", T_tgt_ref)):
        for i, T in enumerate(lst):
            if T.shape != (b, 4, 4):
                raise ValueError(f"{name}[{i}] must be (B, 4, 4) with B = {b}, got {tuple(T.shape)}")
    for what, scales in [("depth_tgt", depth_tgt)] + [(f"depth_refs[{i}]", s) for i, s in enumerate(depth_refs)]:
        if len(scales) < num_scales:
            raise ValueError(f"{what}: num_scales = {num_scales} but only {len(scales)} depth scale(s) given")
        if scales[0].shape != (b, 1, h, w):
            raise ValueError(f"{what}[0] must be full resolution (B, 1, H, W) = {(b, 1, h, w)}, got {tuple(scales[0].shape)}")
        for s in scales[1:num_scales]:
            if s.shape[0] != b:
                raise ValueError(f"{what}: every scale needs batch {b}, got {tuple(s.shape)}")
    if pseudo is not None and pseudo.shape != (b, 1, h, w):
        raise ValueError(f"pseudo_depth_tgt must be (B, 1, H, W) = {(b, 1, h, w)}, got {tuple(pseudo.shape)}")


def _full_res(d: torch.Tensor, h: int, w: int) -> torch.Tensor:
    return d if d.shape[-2:] == (h, w) else F.interpolate(d, size=(h, w), mode="bilinear", align_corners=False)


def _sub_generators(generator: torch.Generator | None, device) -> tuple[torch.Generator, torch.Generator]:
    """One stream per sampler, so switching one term off never changes another term's samples."""
    seeds = torch.randint(0, 2**62, (2,), generator=generator, device=None if generator is None else generator.device).tolist()
    return tuple(torch.Generator(device=device).manual_seed(s) for s in seeds)


def compute_objective(
    tgt: torch.Tensor,
    refs: list[torch.Tensor],
    K: torch.Tensor,
    depth_tgt,
    depth_refs: list,
    T_ref_tgt: list[torch.Tensor],
    T_tgt_ref: list[torch.Tensor],
    pseudo_depth_tgt: torch.Tensor | None,
    cfg: LossConfig,
    generator: torch.Generator | None = None,
) -> ObjectiveOutput:
    """Evaluate the objective for one batch.

    tgt (B, 3, H, W) in [0, 1]; refs: list of R such images; K (B, 3, 3) (or (3, 3)) at (H, W);
    depth_tgt: a (B, 1, H, W) depth or a list of per-scale depths, full resolution first; depth_refs:
    one such entry per reference; T_ref_tgt / T_tgt_ref: per reference (B, 4, 4) (T_ref_tgt maps target
    points into the reference); pseudo_depth_tgt (B, 1, H, W), required by the V3 terms.
    ``generator`` makes the pair sampling reproducible.
    """
    depth_tgt = _as_scales(depth_tgt, "depth_tgt")
    depth_refs = [_as_scales(d, f"depth_refs[{i}]") for i, d in enumerate(depth_refs)]
    _check_inputs(tgt, refs, K, depth_tgt, depth_refs, T_ref_tgt, T_tgt_ref, pseudo_depth_tgt, cfg.num_scales)
    active = active_terms(cfg)
    needs_pseudo = [t for t in ("normal", "ranking", "relative_normal") if active[t]]
    if needs_pseudo and pseudo_depth_tgt is None:
        raise ValueError(f"pseudo_depth_tgt is required by the active term(s) {', '.join(needs_pseudo)} (mode {cfg.mode!r})")
    b, _, h, w = tgt.shape
    K = (K if K.dim() == 3 else K[None]).to(tgt.dtype).expand(b, 3, 3)

    images = prepare_images(tgt, list(refs), cfg.photo_l1_weight, cfg.ssim_window, cfg.use_automask)
    per_scale: list[PhotoGeometry] = []
    for s in range(cfg.num_scales):
        per_scale.append(
            photo_geometry_losses(
                images, K, _full_res(depth_tgt[s], h, w), [_full_res(d[s], h, w) for d in depth_refs],
                list(T_ref_tgt), list(T_tgt_ref), cfg.use_min_reprojection, cfg.use_mask_weighting,
            )
        )
    full = per_scale[0]
    terms: dict[str, torch.Tensor] = {
        "photo": torch.stack([p.photo for p in per_scale]).mean(),
        "geometry": torch.stack([p.geometry for p in per_scale]).mean(),
    }
    zero = tgt.new_zeros(())
    monitor = cfg.monitor_inactive_terms

    def evaluate(name: str, fn) -> torch.Tensor:
        if active[name]:
            return fn()
        if monitor:
            with torch.no_grad():
                return fn()
        return zero

    depth_full = depth_tgt[0]
    terms["smooth"] = evaluate("smooth", lambda: edge_aware_smoothness(depth_full, tgt, cfg.smooth_squared))

    if pseudo_depth_tgt is None:
        for name in ("normal", "ranking", "relative_normal"):
            terms[name] = zero
    else:
        pseudo_ok = pseudo_depth_valid(pseudo_depth_tgt)
        pseudo = torch.where(pseudo_ok, pseudo_depth_tgt, torch.ones_like(pseudo_depth_tgt)).detach()
        need_normals = active["normal"] or active["relative_normal"] or monitor
        if need_normals:
            with torch.set_grad_enabled(torch.is_grad_enabled() and (active["normal"] or active["relative_normal"])):
                normals = geometry.normals_from_points(full.points_tgt)  # reuses L_P's back-projection
            with torch.no_grad():
                pseudo_normals = geometry.depth_to_normals(pseudo, K)
            normal_ok = normal_validity(pseudo_ok)
        rank_gen, ern_gen = _sub_generators(generator, tgt.device)

        def ranking():
            n = h * w
            if cfg.drr_random_sampling:
                num = cfg.ranking_dynamic_pairs or dynamic_count(n, cfg.dynamic_ratio)
                pairs = random_pairs(b, n, num, rank_gen, tgt.device)
            else:
                pairs = dynamic_focused_pairs(full.self_discovered_mask, cfg.dynamic_ratio, cfg.ranking_dynamic_pairs, rank_gen)
            num_global = int(cfg.ranking_global_ratio * n)
            if num_global > 0:
                pairs = pairs.cat(random_pairs(b, n, num_global, rank_gen, tgt.device))
            ranked = depth_full
            if cfg.ranking_depth_normalisation == "mean":
                ranked = depth_full / depth_full.mean(dim=(1, 2, 3), keepdim=True)
            p0, p1 = gather_pixels(ranked, pairs.idx0)[:, 0], gather_pixels(ranked, pairs.idx1)[:, 0]
            s0, s1 = gather_pixels(pseudo_depth_tgt, pairs.idx0)[:, 0], gather_pixels(pseudo_depth_tgt, pairs.idx1)[:, 0]
            if cfg.old_ranking_loss:
                return old_ranking_loss(p0, p1, s0, s1, cfg.old_ranking_tau, pairs.valid)
            return confident_ranking_loss(p0, p1, s0, s1, cfg.ranking_tau, pairs.valid)

        def relative_normal():
            pairs = edge_guided_pairs(
                tgt, cfg.ern_num_anchors, cfg.ern_min_distance, cfg.ern_max_distance, cfg.ern_edge_threshold, ern_gen
            )
            return relative_normal_loss(normals, pseudo_normals, pairs, normal_ok)

        terms["normal"] = evaluate("normal", lambda: normal_matching_loss(normals, pseudo_normals, normal_ok)) if need_normals else zero
        terms["ranking"] = evaluate("ranking", ranking)
        terms["relative_normal"] = evaluate("relative_normal", relative_normal) if need_normals else zero

    total = zero
    for name in TERMS:
        if active[name]:
            total = total + getattr(cfg, f"{name}_weight") * terms[name]
    diagnostics = {"valid_fraction": full.valid_fraction, "inside_fraction": full.inside_fraction}
    return ObjectiveOutput(total, {t: terms[t] for t in TERMS}, active, full.self_discovered_mask, diagnostics)
