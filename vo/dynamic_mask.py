"""Moving-object masks at inference time: depth inconsistent across views, plus residual outliers.

SC-Depth's self-discovered mask compares a view's depth, warped into another view, with that
view's own depth: D_diff = |D_ab - D'_b| / (D_ab + D'_b). Here it is *signed*, which tells a mover
from an occlusion. For a pixel of frame a with point X (from depth_a), moved into frame b
(z = its depth there, D_b = b's depth where it projects):

    s = (D_b - z) / (D_b + z)

- s ~ 0: b sees X where it should: static and visible.
- s < 0: b sees something *in front of* X. Static geometry does that all the time (X is occluded
  in b, or disoccluded in a: the camera moved and revealed it), so it is never flagged.
- s > 0: b sees *through* the place where X is. In a static world that cannot happen: X was not
  there when b was taken, so X belongs to something that moved. Only these pixels are flagged.

So the mask of the current frame marks a mover at its current place (a = cur, b = keyframe), and
the keyframe mask marks it at its keyframe place (a = kf, b = cur); the area a mover uncovers is
background, seen farther than predicted (s < 0), and correctly stays unflagged. b's depth is
min-filtered over a small window first, so a sub-pixel error at a depth edge reads the nearer side
and does not look like "seeing through". Morphological opening removes the remaining edge slivers,
small components are dropped, and dilation makes each mover one blob covering its border.

Residual outliers of the aligner (``AlignResult.outlier_mask``, keyframe pixels) join the keyframe
mask where they cluster: a window with mostly outliers among the selected points is a region the
alignment could not explain (a mover without depth contrast, e.g. moving along the surface).
Those regions are carried into the current frame with the keyframe depth.

The VO loop excludes ``.kf`` from the keyframe's points and ``.cur`` from the current frame
(alignment ``exclude_mask``), and does not fuse ``.cur`` pixels into the map.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vo.align.pyramid import depth_pyramid, intrinsics_pyramid
from vo.geometry import MAX_DEPTH, MIN_DEPTH, backproject_pixels, project, reproject_depth, sample_nearest, transform_points


@dataclass
class DynamicMaskConfig:
    ddiff_threshold: float = 0.05  # signed D_diff above which a pixel is a mover (~10 % nearer than b sees)
    min_depth: float = MIN_DEPTH  # depth units; depths outside [min, max] are not judged
    max_depth: float = MAX_DEPTH
    edge_window_px: int = 3  # min-filter window on the other view's depth (depth-edge tolerance)
    open_px: int = 5  # opening kernel: removes edge slivers and speckle
    min_area_frac: float = 0.002  # components smaller than this fraction of the image are dropped
    dilate_px: int = 9  # grows each blob over the mover's border
    outlier_window_px: int = 31  # window for clustering residual outliers
    outlier_fraction: float = 0.8  # outliers / selected points in the window to call it a mover
    outlier_min_points: int = 12  # outliers needed in the window (real static scenes: ~1 % flagged)
    halvings: int = 1  # the depth test runs at 1/2^halvings resolution (movers are blobs; 4x cheaper)

    def __post_init__(self):
        if not 0 < self.ddiff_threshold < 1:
            raise ValueError(f"DynamicMaskConfig.ddiff_threshold must be in (0, 1), got {self.ddiff_threshold}")
        for name in ("edge_window_px", "open_px", "dilate_px", "outlier_window_px"):
            if getattr(self, name) < 1:
                raise ValueError(f"DynamicMaskConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not 0 <= self.halvings <= 3:
            raise ValueError(f"DynamicMaskConfig.halvings must be in 0..3, got {self.halvings}")


@dataclass
class DynamicMasks:
    cur: np.ndarray  # (H, W) bool, movers in the current frame
    kf: np.ndarray  # (H, W) bool, movers in the keyframe
    # signed D_diff at the resolution it was computed (1/2^halvings), NaN where not comparable;
    # ``ddiff_cur`` / ``ddiff_kf`` give it nearest-upsampled to (H, W) (on demand: rarely needed)
    ddiff_cur_reduced: np.ndarray
    ddiff_kf_reduced: np.ndarray
    scale: int = 1

    @property
    def ddiff_cur(self) -> np.ndarray:
        """(H, W) float32 signed D_diff of the current frame."""
        return _upsample(self.ddiff_cur_reduced, self.cur.shape, self.scale)

    @property
    def ddiff_kf(self) -> np.ndarray:
        """(H, W) float32 signed D_diff of the keyframe."""
        return _upsample(self.ddiff_kf_reduced, self.kf.shape, self.scale)


def _depth(depth, cfg: DynamicMaskConfig, where: str) -> np.ndarray:
    d = np.asarray(depth, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"{where}: expected an (H, W) depth map, got shape {d.shape}")
    ok = np.isfinite(d) & (d >= cfg.min_depth) & (d <= cfg.max_depth)
    return np.where(ok, d, np.float32(0))


def _ellipse(px: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (px, px))


def signed_depth_difference(
    depth_a: np.ndarray, depth_b: np.ndarray, T_b_a: np.ndarray, K: np.ndarray, cfg: DynamicMaskConfig | None = None
) -> np.ndarray:
    """Signed D_diff (H, W) float32 of frame a's pixels against frame b (module docstring);
    NaN where a has no depth, the point leaves b's image, or b has no depth there."""
    cfg = cfg or DynamicMaskConfig()
    da = _depth(depth_a, cfg, "signed_depth_difference: depth_a")
    db = _depth(depth_b, cfg, "signed_depth_difference: depth_b")
    if da.shape != db.shape:
        raise ValueError(f"signed_depth_difference: depth shapes differ: {da.shape} vs {db.shape}")
    return _signed_depth_difference(da, db, T_b_a, K, cfg)


def _signed_depth_difference(da: np.ndarray, db: np.ndarray, T_b_a, K, cfg: DynamicMaskConfig) -> np.ndarray:
    """``signed_depth_difference`` for depths already cleaned by ``_depth``."""
    # Nearest surface of b in a small window: at a depth edge the nearer side wins (never "see-through").
    db_min = cv2.erode(np.where(db > 0, db, np.float32(np.inf)), np.ones((cfg.edge_window_px,) * 2, np.uint8))
    db_min = np.where(np.isfinite(db_min), db_min, np.float32(0))
    r = reproject_depth(da, T_b_a, K)
    db_at = sample_nearest(db_min, r.u, r.v, r.valid)
    z = r.z
    ok = r.valid & (da > 0) & (db_at > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = (db_at - z) / (db_at + z)
    return np.where(ok, s, np.nan).astype(np.float32)


def _px(full_res_px: int, scale: int) -> int:
    """A kernel size given at full resolution, at 1/scale resolution (odd, >= 1)."""
    k = max(1, int(round(full_res_px / scale)))
    return k if k % 2 else k + 1


def clean_mask(mask: np.ndarray, cfg: DynamicMaskConfig, scale: int = 1) -> np.ndarray:
    """Open (drop slivers), drop small components, dilate (one blob per mover, borders included).

    ``scale``: the mask is at 1/scale of the full resolution the kernel sizes refer to.
    """
    m = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, _ellipse(_px(cfg.open_px, scale)))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    min_area = cfg.min_area_frac * mask.size
    keep = np.zeros(n, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_area
    m = keep[labels].astype(np.uint8)
    return cv2.dilate(m, _ellipse(_px(cfg.dilate_px, scale))).astype(bool)


def outlier_regions(outlier_mask: np.ndarray, inlier_mask: np.ndarray, cfg: DynamicMaskConfig) -> np.ndarray:
    """Regions (keyframe pixels) where the aligner's selected points are mostly outliers."""
    win = (cfg.outlier_window_px, cfg.outlier_window_px)
    out = cv2.boxFilter(outlier_mask.astype(np.float32), -1, win, normalize=False)
    used = out + cv2.boxFilter(inlier_mask.astype(np.float32), -1, win, normalize=False)
    seed = (out >= cfg.outlier_min_points) & (out >= cfg.outlier_fraction * np.maximum(used, 1))
    # a seed pixel stands for its whole window
    return cv2.dilate(seed.astype(np.uint8), np.ones(win, np.uint8)).astype(bool)


def warp_mask(mask_a: np.ndarray, depth_a: np.ndarray, T_b_a: np.ndarray, K: np.ndarray, close_px: int = 5) -> np.ndarray:
    """Carry a mask of frame a into frame b by forward-projecting its pixels with a's depth."""
    h, w = mask_a.shape
    vv, uu = np.nonzero(mask_a & (depth_a > 0))
    out = np.zeros((h, w), np.uint8)
    if len(uu):
        Y = transform_points(T_b_a, backproject_pixels(uu, vv, depth_a[vv, uu], K))
        u, v, z = project(Y[Y[:, 2] > 1e-3], K)
        u, v = np.rint(u).astype(np.int64), np.rint(v).astype(np.int64)
        ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        out[v[ok], u[ok]] = 1
    # forward splatting leaves holes where the view stretches: close them
    return cv2.morphologyEx(out, cv2.MORPH_CLOSE, _ellipse(close_px)).astype(bool)


def _upsample(x: np.ndarray, shape: tuple[int, int], scale: int) -> np.ndarray:
    """Nearest upsampling by ``scale`` (coarse pixel i covers fine pixels scale*i ... scale*i+scale-1),
    padded with the edge to ``shape`` (the pyramid cropped odd rows/columns)."""
    if scale == 1:
        return x
    src = x.view(np.uint8) if x.dtype == bool else x
    up = cv2.resize(src, (x.shape[1] * scale, x.shape[0] * scale), interpolation=cv2.INTER_NEAREST)
    h, w = shape
    up = cv2.copyMakeBorder(up, 0, h - up.shape[0], 0, w - up.shape[1], cv2.BORDER_REPLICATE)
    return up.view(x.dtype)


class _ReducedDepth:
    """The keyframe's reduced depth, kept while frames are masked against the same keyframe (a hit
    needs equal contents, compared with a private copy)."""

    def __init__(self):
        self._entry = None

    def get(self, depth: np.ndarray, halvings: int) -> np.ndarray:
        e = self._entry
        if e is not None and e[0] == halvings and e[1].shape == depth.shape and np.array_equal(e[1], depth):
            return e[2]
        reduced = depth_pyramid(depth, halvings + 1)[-1]
        self._entry = (halvings, depth.copy(), reduced)
        return reduced


_KF_REDUCED = _ReducedDepth()


def dynamic_mask(
    depth_kf: np.ndarray,
    T_cur_kf: np.ndarray,
    K: np.ndarray,
    depth_cur: np.ndarray,
    cfg: DynamicMaskConfig | None = None,
    outlier_mask_kf: np.ndarray | None = None,
    inlier_mask_kf: np.ndarray | None = None,
) -> DynamicMasks:
    """Moving-object masks of the current frame and the keyframe.

    ``T_cur_kf`` maps keyframe points into the current frame (the inverse of an ``AlignResult``'s
    ``T_kf_cur``); depths in the same units, 0 = invalid. ``outlier_mask_kf``/``inlier_mask_kf``
    are an ``AlignResult``'s masks (keyframe pixels) to add clustered residual outliers.
    """
    cfg = cfg or DynamicMaskConfig()
    K = np.asarray(K, dtype=np.float64)
    T_cur_kf = np.asarray(T_cur_kf, dtype=np.float64)
    if T_cur_kf.shape != (4, 4) or not np.all(np.isfinite(T_cur_kf)):
        raise ValueError(f"dynamic_mask: T_cur_kf must be a finite (4, 4) transform, got {T_cur_kf.tolist()}")
    d_kf = _depth(depth_kf, cfg, "dynamic_mask: depth_kf")
    d_cur = _depth(depth_cur, cfg, "dynamic_mask: depth_cur")
    if d_kf.shape != d_cur.shape:
        raise ValueError(f"dynamic_mask: depth shapes differ: keyframe {d_kf.shape} vs current {d_cur.shape}")
    shape = d_kf.shape
    # the depth test at reduced resolution: 2x2 valid means (depth edges dropped), exact K
    dk, dc = _KF_REDUCED.get(d_kf, cfg.halvings), depth_pyramid(d_cur, cfg.halvings + 1)[-1]
    K_l = intrinsics_pyramid(K, cfg.halvings + 1)[-1]
    scale = 2**cfg.halvings
    T_kf_cur = np.linalg.inv(T_cur_kf)
    ddiff_cur = _signed_depth_difference(dc, dk, T_kf_cur, K_l, cfg)
    ddiff_kf = _signed_depth_difference(dk, dc, T_cur_kf, K_l, cfg)
    with np.errstate(invalid="ignore"):
        raw_cur = ddiff_cur > cfg.ddiff_threshold
        raw_kf = ddiff_kf > cfg.ddiff_threshold
    mask_cur = _upsample(clean_mask(raw_cur, cfg, scale), shape, scale)
    mask_kf = _upsample(clean_mask(raw_kf, cfg, scale), shape, scale)
    if outlier_mask_kf is not None:
        if inlier_mask_kf is None:
            raise ValueError("dynamic_mask: outlier_mask_kf needs inlier_mask_kf too (the outlier fraction)")
        if outlier_mask_kf.shape != mask_kf.shape or inlier_mask_kf.shape != mask_kf.shape:
            raise ValueError(
                f"dynamic_mask: residual masks {outlier_mask_kf.shape}/{inlier_mask_kf.shape} do not match "
                f"the depth {mask_kf.shape}"
            )
        regions = outlier_regions(outlier_mask_kf, inlier_mask_kf, cfg)
        if regions.any():
            mask_kf |= regions
            mask_cur |= warp_mask(regions, d_kf, T_cur_kf, K)
    return DynamicMasks(cur=mask_cur, kf=mask_kf, ddiff_cur_reduced=ddiff_cur, ddiff_kf_reduced=ddiff_kf, scale=scale)
