"""Monocular depth metrics as SC-DepthV3's ``eval_depth.py`` computes them.

Per image:
1. valid pixels: ``min_depth < gt < max_depth`` (open interval, as the reference code; 0 = no GT);
2. median scaling: ``pred *= median(gt[valid]) / median(pred[valid])`` (numpy median: the mean of the
   two middle values for an even count), then ``pred`` is clamped to ``[min_depth, max_depth]``;
3. AbsRel, SqRel, RMS, RMSlog and the threshold accuracies δ < 1.25, 1.25², 1.25³ over the valid
   pixels.

A sequence's figure is the mean of the per-image values (not a pooled mean over all pixels).

Static/dynamic split (method.md: "after the global median scaling"): the scale of step 2 comes from
*all* valid pixels of the image; the same scaled prediction is then evaluated on the moving-object
pixels and on the rest separately. Every image with a valid static pixel enters the static mean;
only images with at least one valid dynamic pixel enter the dynamic mean (the reference code's rule:
"some images may not have dynamic regions").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

METRIC_KEYS = ("abs_rel", "sq_rel", "rms", "rms_log", "a1", "a2", "a3")
MIN_DEPTH = 0.1  # metres, SC-DepthV3's eval_depth.py
# depth caps by dataset (method.md): indoor 10 m, KITTI 80 m, DDAD 200 m
MAX_DEPTH = {"indoor": 10.0, "kitti": 80.0, "ddad": 200.0}


def depth_errors(gt: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    """The seven metrics over matching 1-D arrays of valid, positive depths (already scaled)."""
    gt = np.asarray(gt, dtype=np.float64)
    pred = np.asarray(pred, dtype=np.float64)
    if gt.shape != pred.shape or gt.ndim != 1:
        raise ValueError(f"depth_errors: gt and pred must be matching 1-D arrays, got {gt.shape} and {pred.shape}")
    if gt.size == 0:
        raise ValueError("depth_errors: no pixels to evaluate")
    if (gt <= 0).any() or (pred <= 0).any():
        raise ValueError("depth_errors: depths must be positive (mask invalid pixels and clamp the prediction first)")
    thresh = np.maximum(gt / pred, pred / gt)
    diff = gt - pred
    log_diff = np.log(gt) - np.log(pred)
    return {
        "abs_rel": float(np.mean(np.abs(diff) / gt)),
        "sq_rel": float(np.mean(diff**2 / gt)),
        "rms": float(np.sqrt(np.mean(diff**2))),
        "rms_log": float(np.sqrt(np.mean(log_diff**2))),
        "a1": float(np.mean(thresh < 1.25)),
        "a2": float(np.mean(thresh < 1.25**2)),
        "a3": float(np.mean(thresh < 1.25**3)),
    }


@dataclass
class ImageDepthErrors:
    """The metrics of one image; ``static``/``dynamic`` only when a mask was given (and the region
    has valid pixels)."""

    full: dict[str, float]
    scale: float  # median(gt) / median(pred) applied to the prediction
    valid_pixels: int
    static: dict[str, float] | None = None
    dynamic: dict[str, float] | None = None
    dynamic_pixels: int = 0


def valid_gt_mask(gt: np.ndarray, min_depth: float = MIN_DEPTH, max_depth: float = MAX_DEPTH["indoor"]) -> np.ndarray:
    gt = np.asarray(gt)
    return np.isfinite(gt) & (gt > min_depth) & (gt < max_depth)


def scale_prediction(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray, median_scaling: bool = True,
                     min_depth: float = MIN_DEPTH, max_depth: float = MAX_DEPTH["indoor"]) -> tuple[np.ndarray, float]:
    """(prediction scaled by median(gt)/median(pred) over ``valid`` and clamped, the scale)."""
    pred = np.asarray(pred, dtype=np.float64)
    ratio = 1.0
    if median_scaling:
        med_pred = float(np.median(pred[valid]))
        if not med_pred > 0:
            raise ValueError(f"predicted depth has median {med_pred} over the valid pixels; cannot scale it")
        ratio = float(np.median(np.asarray(gt, dtype=np.float64)[valid])) / med_pred
    return np.clip(pred * ratio, min_depth, max_depth), ratio


def evaluate_depth_image(
    pred: np.ndarray,
    gt: np.ndarray,
    *,
    max_depth: float,
    min_depth: float = MIN_DEPTH,
    dynamic_mask: np.ndarray | None = None,
    median_scaling: bool = True,
) -> ImageDepthErrors | None:
    """Metrics of one (H, W) prediction against (H, W) GT of the same size (0 = no GT).

    ``dynamic_mask`` (H, W) bool marks moving-object pixels. Returns None when the image has no valid
    GT pixel (such an image is left out of the means, as in the reference code's loaders).
    """
    pred = np.asarray(pred)
    gt = np.asarray(gt)
    if pred.shape != gt.shape or pred.ndim != 2:
        raise ValueError(f"prediction {pred.shape} and ground truth {gt.shape} must be two (H, W) maps of one size")
    if not np.isfinite(pred).all():
        raise ValueError("predicted depth contains NaN or Inf")
    valid = valid_gt_mask(gt, min_depth, max_depth)
    n = int(valid.sum())
    if n == 0:
        return None
    scaled, ratio = scale_prediction(pred, gt, valid, median_scaling, min_depth, max_depth)
    gt_v, pred_v = gt[valid].astype(np.float64), scaled[valid]
    out = ImageDepthErrors(depth_errors(gt_v, pred_v), ratio, n)
    if dynamic_mask is not None:
        dyn = np.asarray(dynamic_mask)
        if dyn.shape != gt.shape:
            raise ValueError(f"dynamic mask {dyn.shape} does not match the ground truth {gt.shape}")
        dyn_v = dyn[valid].astype(bool)
        out.dynamic_pixels = int(dyn_v.sum())
        if out.dynamic_pixels:
            out.dynamic = depth_errors(gt_v[dyn_v], pred_v[dyn_v])
        if out.dynamic_pixels < n:
            out.static = depth_errors(gt_v[~dyn_v], pred_v[~dyn_v])
    return out


def _mean(rows: list[dict[str, float]]) -> dict[str, float]:
    return {k: float(np.mean([r[k] for r in rows])) for k in METRIC_KEYS}


@dataclass
class DepthMetricsAccumulator:
    """Collects ``ImageDepthErrors`` and averages them per image (see the module docstring)."""

    full: list[dict[str, float]] = field(default_factory=list)
    static: list[dict[str, float]] = field(default_factory=list)
    dynamic: list[dict[str, float]] = field(default_factory=list)
    scales: list[float] = field(default_factory=list)
    with_masks: bool = False
    skipped: int = 0  # images without a valid GT pixel

    def add(self, errors: ImageDepthErrors | None, has_mask: bool = False) -> None:
        if errors is None:
            self.skipped += 1
            return
        self.full.append(errors.full)
        self.scales.append(errors.scale)
        if has_mask:
            self.with_masks = True
            if errors.static is not None:
                self.static.append(errors.static)
            if errors.dynamic is not None:
                self.dynamic.append(errors.dynamic)

    def __len__(self) -> int:
        return len(self.full)

    def summary(self) -> dict:
        """``{abs_rel, ..., a3, num_images, scale_mean, scale_std[, static: {...}, dynamic: {...}]}``.

        ``dynamic``/``static`` appear when any image came with a mask; a region no image had is
        reported with its metrics as None and ``num_images`` 0.
        """
        if not self.full:
            raise ValueError("no image had valid ground-truth depth: nothing to average")
        out: dict = _mean(self.full)
        out["num_images"] = len(self.full)
        out["scale_mean"] = float(np.mean(self.scales))
        out["scale_std"] = float(np.std(self.scales))
        if self.with_masks:
            for name, rows in (("dynamic", self.dynamic), ("static", self.static)):
                region = _mean(rows) if rows else {k: None for k in METRIC_KEYS}
                region["num_images"] = len(rows)
                out[name] = region
        return out


def abs_rel_map(pred: np.ndarray, gt: np.ndarray, *, max_depth: float, min_depth: float = MIN_DEPTH,
                median_scaling: bool = True) -> np.ndarray:
    """Per-pixel |pred - gt| / gt after the same scaling and clamping as the metrics; NaN where GT is
    invalid (for error figures)."""
    gt = np.asarray(gt, dtype=np.float64)
    valid = valid_gt_mask(gt, min_depth, max_depth)
    out = np.full(gt.shape, np.nan)
    if valid.any():
        scaled, _ = scale_prediction(pred, gt, valid, median_scaling, min_depth, max_depth)
        out[valid] = np.abs(scaled[valid] - gt[valid]) / gt[valid]
    return out
