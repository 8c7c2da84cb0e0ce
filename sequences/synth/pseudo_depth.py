"""Simulated single-image depth "teacher" (the pseudo-depth of SC-DepthV3, method.md).

A real teacher (LeReS, DPT) gives depth-like values with an unknown scale and shift per image, whose
errors are smooth and low-frequency, and which keep (a) the near/far order of clearly different
depths, (b) smooth surfaces, (c) sharp object boundaries. The simulation builds exactly those from
the ground-truth depth (movers included):

1. geometry smoothed *within* each surface (normalised convolution of inverse depth per surface
   id: exact on the inside of a plane, where inverse depth is affine in the image; rounds the
   creases of an object; never mixes two objects, so boundaries stay sharp);
2. x log-depth errors: a smooth random field over the image (a few control points, bicubic), a
   multiplicative error of a few percent that keeps clearly different depths in order but makes
   the result no affine function of depth; plus noise smoothed within each surface (smooth on a
   surface, independent across boundaries); plus a little white noise;
3. a monotone non-linearity depth**gamma, then a scale and a shift, all drawn per frame (each
   teacher run is independent).
"""

from __future__ import annotations

import cv2
import numpy as np

from sequences.synth.config import SynthConfig


def _smooth_field(rng: np.random.Generator, h: int, w: int, cells: int, std: float) -> np.ndarray:
    """A smooth random field (H, W) with ~``cells`` bumps across the longer side."""
    gw = cells + 3
    gh = max(2, int(round(gw * h / w)))
    grid = rng.normal(0.0, std, (gh, gw)).astype(np.float32)
    return cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)


def _smooth_within(x: np.ndarray, ids: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of x that never mixes values across different ``ids`` (normalised convolution)."""
    if sigma <= 0:
        return x.copy()
    out = x.copy()
    r = int(np.ceil(3 * sigma))
    for i in np.unique(ids):  # one blur per surface in view (tens), each over its bounding box only
        m = ids == i
        rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
        y0, y1 = max(rows[0] - r, 0), min(rows[-1] + r + 1, x.shape[0])
        x0, x1 = max(cols[0] - r, 0), min(cols[-1] + r + 1, x.shape[1])
        mw = m[y0:y1, x0:x1].astype(np.float32)
        # outside the image counts as missing, like another surface
        num = cv2.GaussianBlur(x[y0:y1, x0:x1] * mw, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)
        den = cv2.GaussianBlur(mw, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)
        sub = out[y0:y1, x0:x1]
        sel = mw > 0
        sub[sel] = num[sel] / den[sel]
    return out


def simulate_pseudo_depth(
    depth: np.ndarray, surface_ids: np.ndarray, rng: np.random.Generator, cfg: SynthConfig
) -> np.ndarray:
    """Pseudo-depth (H, W) float32 from GT depth (H, W) metres (0 = invalid) and per-pixel surface ids.

    Larger = farther; unknown scale and shift; positive. Invalid pixels get the farthest valid depth
    (a teacher always answers something there).
    """
    depth = np.asarray(depth, np.float32)
    h, w = depth.shape
    valid = depth > 0
    if not valid.any():
        raise ValueError("simulate_pseudo_depth: the depth map has no valid pixel")
    d = np.where(valid, depth, depth[valid].max())
    ids = np.where(valid, surface_ids, -1)

    inv = _smooth_within(1.0 / d, ids, cfg.pseudo_smooth_px)
    x = -np.log(inv)
    x += _smooth_field(rng, h, w, cfg.pseudo_distortion_cells, cfg.pseudo_distortion)
    # white noise blurred with sigma s keeps 1 / (2 sqrt(pi) s) of its std: draw it larger, so that
    # pseudo_noise is the std of what is left
    s = cfg.pseudo_noise_px
    gain = 2.0 * np.sqrt(np.pi) * s if s > 0 else 1.0
    x += _smooth_within(rng.normal(0.0, cfg.pseudo_noise * gain, (h, w)).astype(np.float32), ids, s)
    x += rng.normal(0.0, cfg.pseudo_noise_after, (h, w)).astype(np.float32)

    gamma = rng.uniform(*cfg.pseudo_gamma_range)
    scale = np.exp(rng.uniform(*np.log(cfg.pseudo_scale_range)))
    y = np.exp(gamma * x)
    shift = rng.uniform(*cfg.pseudo_shift_range) * float(y.min())  # keeps the output positive
    return (scale * (y + shift)).astype(np.float32)
