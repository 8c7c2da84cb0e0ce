"""Depth evaluation of a trained model on a sequence with ground-truth depth (``scvo eval-depth``).

Protocol (SC-DepthV3's ``eval_depth.py``, see ``training.depth_metrics``): the model predicts at its
own resolution (frames stretched to it, as in training) and the prediction is upsampled to the
ground truth's resolution by ``DepthPredictor`` (bilinear in inverse depth); per-image median
scaling over the valid GT pixels ``(min_depth, max_depth)``; metrics averaged over images; the
static/dynamic split from the sequence's moving-object masks after that same (image-wide) scaling.

The depth cap follows the dataset (method.md): 80 m for KITTI, 200 m for DDAD, 10 m otherwise
(indoor: TUM, BONN, NYU, 7-Scenes, the synthetic rooms); ``max_depth`` overrides it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from training.depth_metrics import (
    MAX_DEPTH,
    METRIC_KEYS,
    MIN_DEPTH,
    DepthMetricsAccumulator,
    abs_rel_map,
    evaluate_depth_image,
    scale_prediction,
    valid_gt_mask,
)

_RANGE_RX = re.compile(r"^\s*(-?\d*)\s*:\s*(-?\d*)\s*(?::\s*(\d*)\s*)?$")


def depth_cap_for(sequence) -> tuple[float, str]:
    """(cap in metres, why) for a sequence: KITTI 80, DDAD 200, else indoor 10."""
    words = " ".join(str(x).lower() for x in (sequence.format, getattr(sequence.sensor, "dataset", None) or "",
                                               sequence.name, sequence.path))
    for key in ("kitti", "ddad"):
        if key in words:
            return MAX_DEPTH[key], f"{key} sequence"
    return MAX_DEPTH["indoor"], "indoor default (use --max-depth for outdoor data)"


def select_frames(num_frames: int, spec: str | None) -> np.ndarray:
    """Frame indices from ``None`` (all), ``"A:B[:S]"`` (Python slice) or ``"i,j,k"``."""
    if spec is None or str(spec).strip() == "":
        return np.arange(num_frames)
    text = str(spec).strip()
    m = _RANGE_RX.match(text)
    if m:
        a, b, s = (int(g) if g not in (None, "") else None for g in m.groups())
        if s == 0:
            raise ValueError(f"--frames {spec!r}: step must be positive")
        idx = np.arange(num_frames)[slice(a, b, s)]
    else:
        try:
            idx = np.array([int(p) for p in re.split(r"[,\s]+", text) if p], dtype=np.int64)
        except ValueError:
            raise ValueError(f"--frames: expected 'A:B[:STEP]' or a comma list of indices, got {spec!r}") from None
        bad = idx[(idx < 0) | (idx >= num_frames)]
        if bad.size:
            raise ValueError(f"--frames: index {int(bad[0])} out of range for a sequence of {num_frames} frames")
    if idx.size == 0:
        raise ValueError(f"--frames {spec!r} selects no frame of a sequence of {num_frames} frames")
    return idx


@dataclass
class FigureSample:
    frame: int
    image: np.ndarray  # (H, W, 3) uint8
    pred: np.ndarray  # (H, W) scaled, clamped prediction (metres)
    gt: np.ndarray  # (H, W) metres, 0 = invalid
    error: np.ndarray  # (H, W) abs-rel error, NaN where GT is invalid
    mask: np.ndarray | None = None


@dataclass
class DepthEvalResult:
    metrics: dict  # DepthMetricsAccumulator.summary() (+ dynamic/static when masks exist)
    max_depth: float
    max_depth_source: str
    min_depth: float
    frames: int  # frames evaluated (with valid GT)
    frames_without_gt: int
    per_frame: list[dict] = field(default_factory=list)  # {frame, abs_rel, a1, scale[, dynamic_abs_rel]}
    samples: list[FigureSample] = field(default_factory=list)

    def to_json(self) -> dict:
        out = dict(self.metrics)
        out.update({
            "max_depth": self.max_depth,
            "max_depth_source": self.max_depth_source,
            "min_depth": self.min_depth,
            "frames_without_gt": self.frames_without_gt,
            "protocol": "per-image median scaling, valid GT in (min_depth, max_depth), prediction upsampled "
                        "to GT resolution, mean over images (SC-DepthV3 eval_depth.py)",
        })
        return out


def evaluate_depth(
    model,
    sequence,
    *,
    max_depth: float | None = None,
    min_depth: float = MIN_DEPTH,
    frames: str | np.ndarray | None = None,
    device: str = "cpu",
    batch_size: int = 8,
    median_scaling: bool = True,
    figure_frames: int = 0,
    progress: bool = True,
) -> DepthEvalResult:
    """Evaluate ``model`` (a checkpoint path, ``Checkpoint``, (DepthNet, PoseNet), DepthNet or a
    ``DepthPredictor``) on an opened ``sequence`` (``sequences.open_sequence``).

    ``frames``: indices or a ``select_frames`` spec. ``figure_frames``: keep that many evenly spaced
    frames (image, prediction, GT, error) in ``result.samples`` for ``save_figure``.
    """
    from tqdm import tqdm

    from depth.predictor import DepthPredictor

    if not sequence.has_depth:
        raise ValueError(f"{sequence.path}: sequence has no ground-truth depth to evaluate against")
    if max_depth is None:
        max_depth, cap_source = depth_cap_for(sequence)
    else:
        cap_source = "given"
    if not 0 < min_depth < max_depth:
        raise ValueError(f"need 0 < min_depth < max_depth, got {min_depth} and {max_depth}")
    # anything with DepthPredictor's predict(images, out_size=...) and batch_size is used as it is
    predictor = model if hasattr(model, "predict") else DepthPredictor(model, device=device, batch_size=batch_size)
    idx = frames if isinstance(frames, np.ndarray) else select_frames(len(sequence), frames)
    keep = set(np.linspace(0, len(idx) - 1, figure_frames).round().astype(int).tolist()) if figure_frames > 0 else set()
    acc = DepthMetricsAccumulator()
    with_masks = bool(sequence.has_masks)
    result = DepthEvalResult({}, float(max_depth), cap_source, float(min_depth), 0, 0)

    def flush(batch):
        images = np.stack([f.image for _, f in batch])
        h, w = batch[0][1].depth.shape
        preds = predictor.predict(images, out_size=(w, h)).depth
        for (pos, f), pred in zip(batch, preds):
            mask = f.mask if with_masks else None
            if with_masks and mask is None:
                mask = np.zeros(f.depth.shape, bool)  # a frame without a mask file: nothing moves in it
            err = evaluate_depth_image(pred, f.depth, max_depth=max_depth, min_depth=min_depth,
                                       dynamic_mask=mask, median_scaling=median_scaling)
            acc.add(err, has_mask=with_masks)
            if err is None:
                result.frames_without_gt += 1
                continue
            row = {"frame": int(idx[pos]), "abs_rel": err.full["abs_rel"], "a1": err.full["a1"], "scale": err.scale}
            if err.dynamic is not None:
                row["dynamic_abs_rel"] = err.dynamic["abs_rel"]
                row["dynamic_pixels"] = err.dynamic_pixels
            result.per_frame.append(row)
            if pos in keep:
                valid = valid_gt_mask(f.depth, min_depth, max_depth)
                scaled, _ = scale_prediction(pred, f.depth, valid, median_scaling, min_depth, max_depth)
                result.samples.append(FigureSample(
                    int(idx[pos]), f.image, scaled.astype(np.float32), f.depth,
                    abs_rel_map(pred, f.depth, max_depth=max_depth, min_depth=min_depth, median_scaling=median_scaling),
                    mask,
                ))

    batch: list = []
    no_depth = 0
    for pos, i in enumerate(tqdm(idx, desc="eval-depth", unit="frame", disable=not progress)):
        f = sequence[int(i)]
        if f.depth is None:
            no_depth += 1
            continue
        if batch and f.depth.shape != batch[0][1].depth.shape:
            flush(batch)
            batch = []
        batch.append((pos, f))
        if len(batch) >= predictor.batch_size:
            flush(batch)
            batch = []
    if batch:
        flush(batch)
    result.frames_without_gt += no_depth
    if not len(acc):
        raise ValueError(
            f"{sequence.path}: none of the {len(idx)} selected frames has ground-truth depth in "
            f"({min_depth}, {max_depth}) m"
        )
    result.metrics = acc.summary()
    result.frames = len(acc)
    return result


def format_table(result: DepthEvalResult) -> str:
    """A plain-text table: one row for the full images, plus dynamic/static rows with masks."""
    header = f"{'region':<8} {'images':>6} " + " ".join(f"{k:>8}" for k in METRIC_KEYS)
    lines = [header, "-" * len(header)]

    def row(name, m):
        vals = " ".join(f"{m[k]:8.4f}" if m[k] is not None else f"{'-':>8}" for k in METRIC_KEYS)
        return f"{name:<8} {m['num_images']:>6} {vals}"

    lines.append(row("full", result.metrics))
    for region in ("dynamic", "static"):
        if region in result.metrics:
            lines.append(row(region, result.metrics[region]))
    lines.append(
        f"cap {result.max_depth:g} m ({result.max_depth_source}), min {result.min_depth:g} m; "
        f"median scale {result.metrics['scale_mean']:.4g} ± {result.metrics['scale_std']:.3g}; "
        f"{result.frames_without_gt} frame(s) without valid GT skipped"
    )
    return "\n".join(lines)


def save_figure(result: DepthEvalResult, path: str | Path, title: str = "") -> Path:
    """Image / prediction / ground truth / abs-rel error for the kept frames, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not result.samples:
        raise ValueError("no frames were kept for a figure (evaluate_depth(figure_frames=N))")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = len(result.samples)
    fig, axes = plt.subplots(n, 4, figsize=(14, 2.9 * n), squeeze=False)
    for r, s in enumerate(result.samples):
        gt = np.where(s.gt > 0, s.gt, np.nan)
        vmax = float(np.nanpercentile(gt, 99)) if np.isfinite(gt).any() else result.max_depth
        panels = [
            (s.image, None, f"frame {s.frame}"),
            (s.pred, "magma_r", "prediction (median-scaled), m"),
            (gt, "magma_r", "ground truth, m"),
            (s.error, "inferno", f"abs-rel error (mean {np.nanmean(s.error):.3f})"),
        ]
        for c, (img, cmap, label) in enumerate(panels):
            ax = axes[r, c]
            if cmap is None:
                ax.imshow(img)
                if s.mask is not None and s.mask.any():
                    ax.contour(s.mask.astype(float), levels=[0.5], colors="cyan", linewidths=0.8)
            else:
                kw = dict(vmin=0, vmax=0.5) if c == 3 else dict(vmin=0, vmax=vmax)
                im = ax.imshow(img, cmap=cmap, **kw)
                fig.colorbar(im, ax=ax, fraction=0.035, pad=0.02)
            ax.set_title(label, fontsize=9)
            ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
