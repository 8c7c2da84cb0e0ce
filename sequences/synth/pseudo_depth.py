"""Simulated single-image depth "teacher" (the pseudo-depth of SC-DepthV3, method.md).

A real teacher (LeReS, DPT) gives depth-like values with an unknown scale and shift per image, whose
errors are smooth and low-frequency, and which keep (a) the near/far order of clearly different
depths, (b) smooth surfaces. Two models (``SynthConfig.pseudo_model``), both from the exact depth
(the teacher sees the image, not the depth sensor's holes):

``network`` (the default) makes the errors a monocular network makes:
1. thin structures (nearer than their surroundings, narrower than ``pseudo_thin_px``: table legs,
   shelf edges) are pulled towards the depth behind them, by a random amount per part, past it
   for some (ordering errors on thin structures);
2. noise smooth on each surface and independent across surfaces (as below), then a Gaussian blur
   of log-depth across everything (soft object boundaries) and a smooth random displacement of
   about a pixel (boundaries that do not sit on the image's edges);
3. low-frequency log-depth errors: the distortion field below plus a local scale drift
   (``pseudo_drift``), a little white noise, then depth**gamma, scale and shift per frame.

``exact`` (the model before the network one; exact object boundaries from the surface ids):

1. geometry smoothed *within* each surface (normalised convolution of inverse depth per surface
   id: exact on the inside of a plane, where inverse depth is affine in the image; rounds the
   creases of an object; never mixes two objects, so boundaries stay sharp);
2. log-depth errors: a smooth random field over the image (a few control points, bicubic), a
   multiplicative error of a few percent that keeps clearly different depths in order but makes
   the result no affine function of depth; plus noise that is smooth on each surface and
   independent across surfaces; plus a little white noise;
3. a monotone non-linearity depth**gamma, then a scale and a shift, all drawn per frame (each
   teacher run is independent).
"""

from __future__ import annotations

import cv2
import numpy as np

from sequences.synth.config import SynthConfig


def _smooth_field(rng: np.random.Generator, h: int, w: int, spacing_px: float, std: float) -> np.ndarray:
    """A smooth random field (H, W) of the given std: bicubic through random control points
    ``spacing_px`` pixels apart."""
    gw = int(np.ceil(w / spacing_px)) + 3
    gh = int(np.ceil(h / spacing_px)) + 3
    grid = rng.normal(0.0, std, (gh, gw)).astype(np.float32)
    return cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)


def _smooth_within(x: np.ndarray, ids: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing of x that never mixes values across different ``ids``.

    Separable normalised convolution: along rows, then along columns, each neighbour weighted by the
    Gaussian and by whether it carries the same id (outside the image counts as another id). An
    affine function of the pixel coordinates is kept exactly away from boundaries.
    """
    if sigma <= 0:
        return x.copy()
    r = int(np.ceil(3 * sigma))
    g = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2).astype(np.float32)
    out = x.astype(np.float32)
    for axis in (1, 0):  # a loop over the 2r + 1 offsets, each a whole-image operation
        n = out.shape[axis]
        num = np.zeros_like(out)
        den = np.zeros_like(out)
        for k, gk in zip(range(-r, r + 1), g):
            if abs(k) >= n:
                continue
            dst = [slice(None), slice(None)]
            src = [slice(None), slice(None)]
            dst[axis] = slice(max(0, -k), n - max(0, k))
            src[axis] = slice(max(0, k), n - max(0, -k))
            dst, src = tuple(dst), tuple(src)
            same = (ids[src] == ids[dst]).astype(np.float32) * gk
            num[dst] += same * out[src]
            den[dst] += same
        out = num / den  # den >= g[r] > 0: a pixel always counts itself
    return out


def simulate_pseudo_depth(
    depth: np.ndarray, surface_ids: np.ndarray, rng: np.random.Generator, cfg: SynthConfig
) -> np.ndarray:
    """Pseudo-depth (H, W) float32 from GT depth (H, W) metres (0 = invalid) and per-pixel surface ids.

    Larger = farther; unknown scale and shift; positive. Invalid pixels get the farthest valid depth
    (a teacher always answers something there). ``cfg.pseudo_model`` picks the error model.
    """
    depth = np.asarray(depth, np.float32)
    h, w = depth.shape
    valid = depth > 0
    if not valid.any():
        raise ValueError("simulate_pseudo_depth: the depth map has no valid pixel")
    d = np.where(valid, depth, depth[valid].max())
    ids = np.where(valid, surface_ids, -1)
    if cfg.pseudo_model == "network":
        return _network(d, ids, rng, cfg)

    inv = _smooth_within(1.0 / d, ids, cfg.pseudo_smooth_px)
    x = -np.log(inv)
    x += _smooth_field(rng, h, w, max(w, h) / cfg.pseudo_distortion_cells, cfg.pseudo_distortion)
    x += _surface_noise(ids, rng, cfg)
    return _teacher_output(x, rng, cfg)


def _teacher_output(x: np.ndarray, rng: np.random.Generator, cfg: SynthConfig) -> np.ndarray:
    """Log-depth x plus a little white noise, then depth**gamma, a scale and a shift drawn per frame."""
    x = x + rng.normal(0.0, cfg.pseudo_noise_after, x.shape).astype(np.float32)
    gamma = rng.uniform(*cfg.pseudo_gamma_range)
    scale = np.exp(rng.uniform(*np.log(cfg.pseudo_scale_range)))
    y = np.exp(gamma * x)
    shift = rng.uniform(*cfg.pseudo_shift_range) * float(y.min())  # keeps the output positive
    return (scale * (y + shift)).astype(np.float32)


def _surface_noise(ids: np.ndarray, rng: np.random.Generator, cfg: SynthConfig) -> np.ndarray:
    """Log-depth noise smooth on each surface and independent across surfaces: two smooth fields
    mixed with random weights per surface id, of std ``pseudo_noise``."""
    h, w = ids.shape
    spacing = max(w, h) / cfg.pseudo_noise_cells
    n1 = _smooth_field(rng, h, w, spacing, 1.0)
    n2 = _smooth_field(rng, h, w, spacing, 1.0)
    uid, inverse = np.unique(ids, return_inverse=True)
    ab = rng.normal(0.0, np.sqrt(0.5), (len(uid), 2)).astype(np.float32)
    a, b = ab[inverse.reshape(h, w), 0], ab[inverse.reshape(h, w), 1]
    return cfg.pseudo_noise / max(float(np.std(n1)), 1e-6) * (a * n1 + b * n2)  # bicubic lowers the std


def thin_structures(d: np.ndarray, width_px: int, margin: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """(mask, depth behind): pixels of structures nearer than their surroundings by more than
    ``margin`` (relative) and narrower than ``width_px``, and the depth a grey-level closing (max
    then min over a ``width_px`` square) puts there: the surface behind them."""
    k = np.ones((width_px, width_px), np.uint8)
    behind = cv2.morphologyEx(d.astype(np.float32), cv2.MORPH_CLOSE, k, borderType=cv2.BORDER_REPLICATE)
    return behind > d * (1.0 + margin), behind


def _network(d: np.ndarray, ids: np.ndarray, rng: np.random.Generator, cfg: SynthConfig) -> np.ndarray:
    """The ``network`` model of the module docstring, on the hole-filled depth d (H, W)."""
    h, w = d.shape
    x = np.log(d).astype(np.float32)
    if cfg.pseudo_thin_px >= 2:
        thin, behind = thin_structures(d, cfg.pseudo_thin_px)
        n, labels = cv2.connectedComponents(thin.astype(np.uint8), connectivity=8)
        pull = rng.uniform(*cfg.pseudo_thin_pull, n).astype(np.float32)  # one amount per thin part
        x = np.where(thin, x + pull[labels] * (np.log(behind) - x), x).astype(np.float32)
    x += _surface_noise(ids, rng, cfg)
    if cfg.pseudo_boundary_blur_px > 0:
        x = cv2.GaussianBlur(x, (0, 0), cfg.pseudo_boundary_blur_px, borderType=cv2.BORDER_REPLICATE)
    if cfg.pseudo_boundary_shift_px > 0:
        spacing = max(w, h) / cfg.pseudo_noise_cells
        du = _smooth_field(rng, h, w, spacing, 1.0)
        dv = _smooth_field(rng, h, w, spacing, 1.0)
        s = cfg.pseudo_boundary_shift_px / max(float(np.std(du)), 1e-6)
        vv, uu = np.mgrid[0:h, 0:w].astype(np.float32)
        x = cv2.remap(x, uu + s * du, vv + s * dv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    x += _smooth_field(rng, h, w, max(w, h) / cfg.pseudo_distortion_cells, cfg.pseudo_distortion)
    x += _smooth_field(rng, h, w, max(w, h) / cfg.pseudo_drift_cells, cfg.pseudo_drift)
    return _teacher_output(x, rng, cfg)
