"""Undo a DepthNet's depth compression: the exponent p in z_true ~ d ** p, from the tracker's geometry.

Why. The flow tracker takes each essential-matrix step's length from the keyframe's DepthNet depth
d at the triangulated inliers, s = median(d / z_tri) (``vo.mono.scale``). That is exact when d is
true depth up to one scale. A weakly trained DepthNet instead compresses depth: the KITTI 07 model
adapted for 8 CPU minutes predicts 0.18-0.21 units from the 5th to the 95th percentile of a frame
whose scene spans 5-80 m (log-depth spread ~0.04 against ~0.8). Its order is still right, but the
ratio d / z_tri then depends on *which* points are matched: near road points leave the view first,
so a frame two steps from its keyframe got a step length ~10 % shorter (relative to the truth) than
a frame one step away, and keyframe edges of 2 or 3 frames disagreed in scale by 20-60 %.

Model. Depth is right up to a monotone power law, log z_true = p log d + const (affine in log
depth). p = 1 for a network that is right up to scale; p > 1 stretches a compressed depth.

Estimate (ground truth never read). Every essential-matrix frame triangulates its inliers with a
unit baseline; their inverse depths rho (``inverse_depth_unit_baseline``, stable for far points,
rho -> 0) should be c * d ** -p for one c per frame. For each exponent of a grid the frame's best c
is solved in closed form and the robust (Huber) cost of rho - c d ** -p, in units of the frame's
own noise scale, is added to a running total over the run; the estimate is the total's minimum
(parabola through the grid neighbours). Frames with no translation have flat cost curves and
weigh nothing. The estimate stays on the grid (``CalibrationConfig.exponent_range``, 1-10): a
network that has learnt almost no depth yet (a 70-iteration 7-Scenes checkpoint: log-depth spread
0.002) asks for more and gets the grid's end, which leaves its depth as flat as it was.

Use. Each new keyframe's depth becomes d_ref * (d / d_ref) ** p with d_ref the first keyframe's
median depth, so the units stay those of the network near the scene's usual depth (the map and the
pose graph keep one scale while p settles). ``DepthExponent.raw`` undoes it to feed the estimator.
"""

from __future__ import annotations

import numpy as np

from vo.mono.config import CalibrationConfig
from vo.mono.motion import normalise


def inverse_depth_unit_baseline(pts_kf: np.ndarray, pts_cur: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Inverse keyframe depth rho per match from the two views with |t| = 1: the least-squares
    solution of b x (R a + rho t) = 0 (a, b the normalised rays), rho = -((b x t).(b x R a)) / |b x t|^2.
    0 for a point at infinity, noisy but unbiased in parallax, negative when noise puts it behind
    the cameras (kept: dropping those would bias far points); nan only at the epipole."""
    a, b = normalise(pts_kf, K), normalise(pts_cur, K)
    n = len(a)
    ah = np.c_[a, np.ones(n)]
    bh = np.c_[b, np.ones(n)]
    t = np.ravel(t) / max(float(np.linalg.norm(t)), 1e-12)
    Ra = ah @ np.asarray(R, np.float64).T
    bxt = np.cross(bh, t)
    bxRa = np.cross(bh, Ra)
    den = np.einsum("ij,ij->i", bxt, bxt)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = -np.einsum("ij,ij->i", bxt, bxRa) / den
    return np.where(np.isfinite(rho) & (den > 1e-12), rho, np.nan)


def exponent_costs(depth: np.ndarray, rho: np.ndarray, exponents: np.ndarray, huber_k: float = 1.345, max_points: int = 500) -> np.ndarray:
    """Robust cost of rho ~ c * depth ** -p for each exponent p (c fitted per p in closed form),
    residuals in units of the frame's noise scale (1.4826 MAD at the least-squares best exponent)."""
    ok = np.isfinite(rho) & np.isfinite(depth) & (depth > 0)
    d, r = np.asarray(depth, np.float64)[ok], np.asarray(rho, np.float64)[ok]
    if len(d) == 0:
        return np.zeros(len(exponents))
    if len(d) > max_points:  # a regular subsample: the estimate pools many frames anyway
        keep = np.linspace(0, len(d) - 1, max_points).astype(np.int64)
        d, r = d[keep], r[keep]
    logx = np.log(d / np.median(d))  # relative depths: no overflow at large exponents
    e = np.asarray(exponents, np.float64)
    if len(e) > 1 and np.allclose(np.diff(e), e[1] - e[0]):  # an even grid: powers by products, not exps
        X = np.empty((len(e), len(d)))
        X[0] = np.exp(-e[0] * logx)
        X[1:] = np.exp(-(e[1] - e[0]) * logx)
        np.cumprod(X, axis=0, out=X)
    else:
        X = np.exp(-np.outer(e, logx))  # (P, N)
    xx = np.einsum("pn,pn->p", X, X)
    xr = X @ r
    c = xr / np.maximum(xx, 1e-300)
    best = int(np.argmax(xr * c))  # least squares: the smallest r.r - (x.r)^2 / x.x
    sigma = max(1.4826 * float(np.median(np.abs(r - c[best] * X[best]))), 1e-12)
    z = np.abs(r[None, :] - c[:, None] * X) * (1.0 / sigma)
    m = np.minimum(z, huber_k)
    return (m * (z - 0.5 * m)).sum(axis=1)  # Huber: z^2/2 inside k, k z - k^2/2 beyond


class DepthExponent:
    """The run's estimate of p (see the module docstring) and the linearisation of keyframe depth."""

    def __init__(self, cfg: CalibrationConfig):
        self.cfg = cfg
        lo, hi = cfg.exponent_range
        self.exponents = np.arange(lo, hi + 0.5 * cfg.exponent_step, cfg.exponent_step)
        self.total = np.zeros(len(self.exponents))
        self.frames = 0
        self.reference: float | None = None  # d_ref: the first keyframe's median network depth

    @property
    def estimating(self) -> bool:
        """Whether frames are measured (on, and no ``fixed_exponent``)."""
        return self.cfg.enabled and self.cfg.fixed_exponent == 0

    @property
    def exponent(self) -> float:
        """The current estimate (1 until ``min_frames`` frames have been measured, or when off;
        ``fixed_exponent`` when set)."""
        if self.cfg.enabled and self.cfg.fixed_exponent > 0:
            return float(self.cfg.fixed_exponent)
        if not self.cfg.enabled or self.frames < self.cfg.min_frames:
            return 1.0
        i = int(np.argmin(self.total))
        p = float(self.exponents[i])
        if 0 < i < len(self.total) - 1:  # parabola through the neighbours
            a, b, c = self.total[i - 1 : i + 2]
            den = a - 2 * b + c
            if den > 0:
                p += 0.5 * (a - c) / den * self.cfg.exponent_step
        return p

    def update(self, depth_raw: np.ndarray, rho: np.ndarray) -> None:
        """Add one essential-matrix frame: the raw network depth and unit-baseline inverse depth
        of its inliers."""
        if not self.estimating or int(np.isfinite(rho).sum()) < self.cfg.min_points:
            return
        self.total += exponent_costs(depth_raw, rho, self.exponents, max_points=self.cfg.max_points)
        self.frames += 1

    def linearise(self, depth_raw: np.ndarray, exponent: float) -> np.ndarray:
        """d_ref * (d / d_ref) ** exponent (0 where there is no depth); sets d_ref on first use."""
        d = np.asarray(depth_raw, np.float32)
        if self.reference is None:
            ok = np.isfinite(d) & (d > 0)
            self.reference = float(np.median(d[ok])) if ok.any() else 1.0
        if exponent == 1.0:
            return d
        ok = np.isfinite(d) & (d > 0)
        out = np.zeros_like(d)
        out[ok] = self.reference * (d[ok] / self.reference) ** exponent
        return out

    def raw(self, depth_lin: np.ndarray, exponent: float) -> np.ndarray:
        """The inverse of ``linearise`` at that exponent."""
        d = np.asarray(depth_lin, np.float64)
        if exponent == 1.0 or self.reference is None:
            return d
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.reference * (d / self.reference) ** (1.0 / exponent)
