"""Point-pair sampling for the V3 losses, batched over images and reproducible from a torch.Generator.

Pairs are flat pixel indices (row * W + col) of shape (B, N): point 0 and point 1 of each pair.

- ``dynamic_focused_pairs`` (DRR): per image, rank the self-discovered mask M_s; the lowest
  ``dynamic_ratio`` (20 %) of pixels are "dynamic". Every dynamic pixel (or ``num_pairs`` of them,
  drawn with replacement) is paired with a pixel drawn uniformly from the static remainder.
- ``random_pairs``: both points uniform over the image. Used for DRR's global pairs and as the
  "random instead of dynamic-focused" ablation.
- ``edge_guided_pairs`` (ERN): anchors drawn at strong image-gradient pixels (Sobel magnitude of the
  grey image >= ``edge_threshold`` x its per-image maximum). Along the gradient direction (across the
  edge) four points are placed, two on each side at random distances in [min_distance, max_distance]
  px, ordered a (far, -), b (near, -), c (near, +), d (far, +); neighbours are paired: (a, b), (b, c),
  (c, d), so (b, c) straddles the edge. Unlike the released code the direction keeps its sign
  (``abs(cos)``/``abs(sin)`` there sends points along the wrong diagonal for half the edge angles).
  A fixed number of anchors per image (drawn with replacement) keeps the batch vectorised; the
  released code uses as many anchors as there are edge pixels, also samples around edges of the
  pseudo-normal map and skips image edges that are pseudo-depth edges. Those two extras are not in
  method.md and are not done here.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F


@dataclass
class PointPairs:
    idx0: torch.Tensor  # (B, N) long, flat pixel index of point 0
    idx1: torch.Tensor  # (B, N) long, flat pixel index of point 1
    valid: torch.Tensor | None = None  # (B, N) bool, or None when every pair is usable

    def cat(self, other: "PointPairs") -> "PointPairs":
        def v(p):
            return torch.ones_like(p.idx0, dtype=torch.bool) if p.valid is None else p.valid

        valid = None if self.valid is None and other.valid is None else torch.cat([v(self), v(other)], 1)
        return PointPairs(torch.cat([self.idx0, other.idx0], 1), torch.cat([self.idx1, other.idx1], 1), valid)


def gather_pixels(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Values of x (B, C, H, W) at flat pixel indices idx (B, N) -> (B, C, N)."""
    b, c = x.shape[:2]
    return x.reshape(b, c, -1).gather(2, idx.unsqueeze(1).expand(b, c, idx.shape[1]))


def random_pairs(
    batch: int, num_pixels: int, num_pairs: int, generator: torch.Generator | None = None, device=None
) -> PointPairs:
    """``num_pairs`` pairs per image, both points uniform over ``num_pixels`` pixels."""
    idx = torch.randint(0, num_pixels, (2, batch, num_pairs), generator=generator, device=device)
    return PointPairs(idx[0], idx[1])


def dynamic_count(num_pixels: int, dynamic_ratio: float) -> int:
    """How many pixels count as dynamic: the lowest ``dynamic_ratio`` of the mask, at least 1."""
    if not 0.0 < dynamic_ratio < 1.0:
        raise ValueError(f"dynamic_ratio must be in (0, 1), got {dynamic_ratio}")
    return min(max(int(dynamic_ratio * num_pixels), 1), num_pixels - 1)


def dynamic_focused_pairs(
    mask: torch.Tensor,
    dynamic_ratio: float = 0.2,
    num_pairs: int | None = None,
    generator: torch.Generator | None = None,
) -> PointPairs:
    """Pairs (dynamic pixel, static pixel) from the self-discovered mask (B, 1, H, W).

    ``num_pairs=None`` pairs every dynamic pixel once (the released code); otherwise that many
    dynamic pixels are drawn with replacement. The result depends only on the mask and the generator.
    """
    if mask.dim() != 4 or mask.shape[1] != 1:
        raise ValueError(f"mask must be (B, 1, H, W), got {tuple(mask.shape)}")
    b = mask.shape[0]
    n = mask.shape[2] * mask.shape[3]
    k = dynamic_count(n, dynamic_ratio)
    # unstable sort: half the cost of a stable one; ties (e.g. M_s = 1 where unseen) are still
    # broken deterministically for a given device
    order = torch.sort(mask.detach().reshape(b, n), dim=1).indices  # ascending M_s
    dynamic, static = order[:, :k], order[:, k:]
    if num_pairs is None:
        idx0 = dynamic
    else:
        pick = torch.randint(0, k, (b, num_pairs), generator=generator, device=mask.device)
        idx0 = dynamic.gather(1, pick)
    partner = torch.randint(0, n - k, idx0.shape, generator=generator, device=mask.device)
    return PointPairs(idx0, static.gather(1, partner))


def _sobel_kernels(dtype, device) -> torch.Tensor:
    """(2, 1, 3, 3) normalised Sobel kernels for d/du and d/dv (v grows downwards)."""
    du = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]], dtype=dtype, device=device) / 8
    return torch.stack([du, du.t()])[:, None]


def image_edges(img: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Sobel gradient magnitude (B, 1, H, W) and gradient (B, 2, H, W) = (d/du, d/dv) of the
    channel-mean image (normalised kernels: a unit step gives magnitude 0.5 next to it)."""
    # a plain conv2d: kornia.filters.spatial_gradient gives the same values but measured ~15x slower here
    grey = F.pad(img.mean(1, keepdim=True), (1, 1, 1, 1), mode="replicate")
    grad = F.conv2d(grey, _sobel_kernels(img.dtype, img.device))  # (B, 2, H, W): d/du, d/dv
    return (grad * grad).sum(1, keepdim=True).sqrt(), grad


def edge_guided_pairs(
    img: torch.Tensor,
    num_anchors: int = 10000,
    min_distance: int = 3,
    max_distance: int = 19,
    edge_threshold: float = 0.1,
    generator: torch.Generator | None = None,
    edges: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> PointPairs:
    """3 * num_anchors pairs per image around image edges (see the module docstring); ``edges`` is
    ``image_edges(img)`` when already computed.

    An image with no edge at all (flat) gets its pairs marked invalid rather than an error.
    """
    if not 1 <= min_distance <= max_distance:
        raise ValueError(f"need 1 <= min_distance <= max_distance, got {min_distance}, {max_distance}")
    b, _, h, w = img.shape
    mag, grad = image_edges(img) if edges is None else edges
    mag = mag.detach().reshape(b, -1)
    is_edge = (mag >= edge_threshold * mag.amax(1, keepdim=True)) & (mag > 1e-6)
    has_edge = is_edge.any(1, keepdim=True)
    weights = torch.where(has_edge, is_edge, torch.ones_like(is_edge)).to(img.dtype)
    anchor = torch.multinomial(weights, num_anchors, replacement=True, generator=generator)  # (B, N)
    # the unit gradient direction, only at the anchors (they are on edges, so it is well defined)
    direction = grad.detach().reshape(b, 2, -1).gather(2, anchor.unsqueeze(1).expand(b, 2, num_anchors))
    direction = direction * torch.rsqrt((direction * direction).sum(1, keepdim=True).clamp(min=1e-24))
    dist = torch.randint(min_distance, max_distance + 1, (b, 4, num_anchors), generator=generator, device=img.device)
    dist = dist.to(img.dtype)
    # signed offsets along the direction: a (far -), b (near -), c (near +), d (far +)
    # (minimum/maximum of two slices: amin over a dim of 2 is ~100x slower on CPU)
    offsets = torch.stack([
        -torch.maximum(dist[:, 0], dist[:, 1]), -torch.minimum(dist[:, 0], dist[:, 1]),
        torch.minimum(dist[:, 2], dist[:, 3]), torch.maximum(dist[:, 2], dist[:, 3]),
    ], 1)
    u0 = (anchor % w).to(img.dtype).unsqueeze(1)
    v0 = torch.div(anchor, w, rounding_mode="floor").to(img.dtype).unsqueeze(1)
    u = torch.round(u0 + offsets * direction[:, 0:1]).clamp(0, w - 1).long()
    v = torch.round(v0 + offsets * direction[:, 1:2]).clamp(0, h - 1).long()
    pts = v * w + u  # (B, 4, N)
    idx0 = pts[:, :3].reshape(b, -1)
    idx1 = pts[:, 1:].reshape(b, -1)
    return PointPairs(idx0, idx1, has_edge.expand_as(idx0).clone())
