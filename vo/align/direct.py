"""Dense direct RGB-D alignment of a frame against a keyframe (photometric + geometric, robust, LM).

Model. A keyframe point X (back-projected from the keyframe depth at a selected pixel p) is moved
into the current frame, Y = T_cur_kf · X, and projected, q = pi(Y). Two residuals per point:
- photometric  r_I = I_cur(q) - (a · I_kf(p) + b), with an optional affine brightness (a, b) as in DSO;
- geometric    r_D = (D_cur(q) - Y_z) / (D_cur(q) + Y_z), the same normalisation as SC-Depth's
  D_diff, so it is unit-free (works with metric sensor depth and with network depth units).
Each is scaled by a robust scale (1.4826 · MAD, floored) and weighted by IRLS weights of a robust
loss (Cauchy by default: redescending like Tukey, so a mover covering a fifth of the image does not
pull the estimate as it does with Huber, yet smooth enough not to lock onto a wrong basin as Tukey
did on real pairs); outliers get weight ~0, and pixels in an ``exclude_mask`` none.

Solver. Coarse-to-fine Levenberg-Marquardt on T_cur_kf <- T_cur_kf · exp(delta), delta = (v, w),
jointly with (a, b). The photometric Jacobian is taken at the keyframe, inverse-compositional style:
at the solution I_cur(pi(T · Y)) ~ a · I_kf(pi(Y)), so dr_I/ddelta ~ a · grad I_kf(p) · dpi(X) ·
[I | -[X]x] is a constant of the keyframe, computed once in ``prepare_reference`` (no current-image
gradients, no per-iteration Jacobian assembly for the dominant term; Klose et al. 2013 found IC as
accurate as forward-compositional and cheaper). The geometric residual has no IC form (its template
moves with the warp), so its Jacobian is forward-compositional from the current depth's gradient.
Both Jacobians are w.r.t. the same delta, so they are summed in one 8x8 normal equation.

Speed. Semi-dense selection (DSO/LSD style): in each block of the image the pixel with the largest
intensity gradient and a usable depth, a few thousand points per level. One iteration is one pass
over those points with a bilinear gather of a 4-channel current image (intensity, depth, depth
gradients). The default backend runs each level's whole Levenberg-Marquardt loop compiled
(``vo/align/kernels.py``, numba: residuals, Jacobians, robust weights and the normal equations fused
per point; the first use on a machine compiles, ~25 s, then numba's disk cache serves it); the
numpy code below is the reference it is tested against (``AlignConfig.backend = "numpy"``: a handful
of vectorised operations per iteration, whose per-call overhead dominated at these sizes;
benches/bench_align.py times both). Photometric and geometric rows are stacked, so the normal
equations are one (2N, 8) product and the robust weights and cost one pass; coarse levels stop at
looser step tolerances (they only hand a basin to the next level). A frame aligned again with the
same contents (second opinion, re-alignment, covisibility edges) reuses its prepared pyramid.

Structure. ``align_prepared`` runs ``solve_level`` coarse to fine (a coarse level with fewer than
``min_level_points`` residuals is skipped; the finest level's own failure fails the alignment, no
coarser state is returned), then ``_quality_gate`` on the finest level's statistics, then
``alignment_information`` and the inlier/outlier point masks.

Output. ``AlignResult`` with T_kf_cur and the Gauss-Newton information (affine terms marginalised by
Schur complement) converted to GTSAM's convention (see result.py). Failures (too few pixels, no
descent (LM damping past ``lm_lambda_max``), high residuals, divergence, NaN) return the initial
guess with success=False, never a NaN pose.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from vo.align.pyramid import (
    bilinear_gather,
    clean_depth,
    depth_gradients,
    depth_pyramid,
    image_gradients,
    image_pyramid,
    intrinsics_pyramid,
    to_gray,
)
from vo.align.result import (
    AlignResult,
    failed_result,
    information_left_to_gtsam,
    invert_se3,
    pose_error,
    se3_retract,
)
from vo.geometry import MAX_DEPTH, MIN_DEPTH, backproject_pixels


@dataclass
class AlignConfig:
    # pyramid and selection
    levels: int = 4  # 320x256 -> 40x32 at the coarsest level
    # LM iterations per level, finest level first (7-Scenes excerpt, graph + loops, in-sample: (3, 4, 6, 10)
    # 2.92 cm, as (4, 4, 6, 10); (4, 3, 4, 6) 2.99 cm)
    iterations: tuple[int, ...] = (3, 4, 6, 10)
    num_points: int = 2500  # selected keyframe points at the finest level (block-wise gradient maxima)
    # level l selects num_points * factor^l points; cheaper coarse levels, but 0.5 gave 3.18 cm instead of
    # 2.96 cm on the 7-Scenes excerpt (graph + loops, in-sample), so all levels keep num_points by default
    coarse_points_factor: float = 1.0
    grad_threshold: float = 0.01  # |grad I| per pixel (I in [0, 1]) below which a point is geometric-only
    min_depth: float = MIN_DEPTH  # depth units (metres for sensor depth)
    max_depth: float = MAX_DEPTH
    depth_edge_ratio: float = 1.1  # neighbouring depths differing more than this are a depth edge
    # residuals
    use_photometric: bool = True
    use_geometric: bool = True  # only when the current frame has depth
    photometric_weight: float = 1.0  # multiplies the robustly normalised photometric term
    geometric_weight: float = 1.0
    affine_brightness: bool = True  # estimate I_cur ~ a * I_kf + b (DSO-style exposure change)
    brightness_prior: float = 1e-4  # per-point weight pulling (a, b) to (1, 0): keeps them defined on flat images
    robust_loss: Literal["huber", "cauchy", "tukey"] = "cauchy"  # redescending, yet smooth: see benches
    huber_k: float = 1.345  # in robust-scale units (95 % efficiency at the Gaussian)
    cauchy_c: float = 2.3849
    tukey_c: float = 4.685
    min_sigma_photometric: float = 2e-3  # floors of the robust scales (noise-free synthetic data)
    min_sigma_geometric: float = 5e-4
    inlier_sigma: float = 3.0  # a point is an inlier when every residual is within this many scales
    # solver: Levenberg-Marquardt, H + lambda diag(H); lambda shrinks after a step that lowers the
    # cost and grows after one that does not; past lm_lambda_max no step descends: a failure.
    lm_lambda_init: float = 1e-4
    lm_lambda_max: float = 1e3
    lm_lambda_min: float = 1e-9
    lm_lambda_decrease: float = 0.25  # factor after an accepted step
    lm_lambda_increase: float = 8.0  # factor after a rejected step
    min_level_points: int = 30  # residuals a level needs to be solved (a coarser one is skipped below it)
    step_tol_translation: float = 1e-4  # depth units; a level stops when a step is smaller
    step_tol_rotation: float = 1e-4  # rad
    # level l stops at the tolerances x factor^l: coarse levels only need to hand over a basin (7-Scenes
    # excerpt, 500 frames, graph + loops: 4.0 -> ATE 2.92 cm and 40 % fewer residual evaluations than
    # 1.0 -> 2.96 cm; 2.0 -> 2.96 cm; in-sample)
    coarse_step_tol_factor: float = 4.0
    information_scale: float = 1.0  # multiplies the Gauss-Newton information (pixels are correlated)
    # inner loop: "numba" (compiled, fused: vo/align/kernels.py) or "numpy" (the reference; same maths)
    backend: Literal["numba", "numpy"] = "numba"
    # tracking-loss detection
    min_valid_points: int = 150  # valid residual points at the finest level
    min_valid_ratio: float = 0.15  # of the selected points
    # Defaults suit sensor depth; network depth (monocular) is less consistent: loosen max_geometric_median.
    min_inlier_ratio: float = 0.6
    max_photometric_median: float = 0.05  # median |r_I| over valid points (intensity in [0, 1])
    max_geometric_median: float = 0.02  # median |r_D| (~4 % depth disagreement; sensor depth gives ~0.002)
    max_translation_change: float = 0.5  # from the initial guess, depth units
    max_rotation_change_deg: float = 30.0
    brightness_gain_range: tuple[float, float] = (0.5, 2.0)

    def __post_init__(self):
        if self.levels < 1:
            raise ValueError(f"AlignConfig.levels must be >= 1, got {self.levels}")
        if len(self.iterations) < self.levels:
            raise ValueError(
                f"AlignConfig.iterations needs one count per level ({self.levels}), got {list(self.iterations)}"
            )
        if self.robust_loss not in ("huber", "cauchy", "tukey"):
            raise ValueError(f"AlignConfig.robust_loss must be 'huber', 'cauchy' or 'tukey', got {self.robust_loss!r}")
        if not (self.use_photometric or self.use_geometric):
            raise ValueError("AlignConfig: at least one of use_photometric / use_geometric must be true")
        if not (0 < self.lm_lambda_decrease < 1 < self.lm_lambda_increase):
            raise ValueError(
                "AlignConfig: need 0 < lm_lambda_decrease < 1 < lm_lambda_increase, got "
                f"{self.lm_lambda_decrease}, {self.lm_lambda_increase}"
            )
        if not (0 < self.lm_lambda_min <= self.lm_lambda_init <= self.lm_lambda_max):
            raise ValueError(
                "AlignConfig: need 0 < lm_lambda_min <= lm_lambda_init <= lm_lambda_max, got "
                f"{self.lm_lambda_min}, {self.lm_lambda_init}, {self.lm_lambda_max}"
            )
        if not (0 < self.coarse_points_factor <= 1 and self.coarse_step_tol_factor >= 1):
            raise ValueError(
                "AlignConfig: need 0 < coarse_points_factor <= 1 and coarse_step_tol_factor >= 1, got "
                f"{self.coarse_points_factor}, {self.coarse_step_tol_factor}"
            )
        if self.backend not in ("numba", "numpy"):
            raise ValueError(f"AlignConfig.backend must be 'numba' or 'numpy', got {self.backend!r}")
        if self.min_level_points < 8:
            raise ValueError(f"AlignConfig.min_level_points must be >= 8 (8 unknowns), got {self.min_level_points}")


# --- keyframe side ---------------------------------------------------------------------------------


@dataclass
class ReferenceLevel:
    K: np.ndarray  # (3, 3) at this level
    shape: tuple[int, int]  # (H, W)
    uv: np.ndarray  # (N, 2) int32 pixel of each point at this level
    points: np.ndarray  # (N, 3) float32 keyframe-frame points
    intensity: np.ndarray  # (N,) float32
    J_photo: np.ndarray  # (N, 8) float32: d r_I / d (v, w, a, b) at the keyframe for a = 1
    photo_ok: np.ndarray  # (N,) bool: gradient above threshold (photometric residual used)


@dataclass
class AlignmentReference:
    """Everything about a keyframe the aligner needs, computed once per keyframe."""

    K: np.ndarray
    shape: tuple[int, int]  # (H, W) at full resolution
    levels: list[ReferenceLevel]
    gray: np.ndarray = field(repr=False)  # (H, W) float32 full resolution
    depth: np.ndarray = field(repr=False)  # (H, W) float32, 0 invalid


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (N, 3) arrays (np.cross has a large fixed overhead)."""
    out = np.empty_like(b)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def _check_K(K, where: str) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"{where}: K must be a finite (3, 3) intrinsics matrix with fx, fy > 0, got {K.tolist()}")
    return K


def _pool_mask(mask: np.ndarray, levels: int) -> list[np.ndarray]:
    """Any-pooling pyramid of a bool mask (a coarse pixel is masked when any of its 2x2 children is)."""
    out = [mask]
    for _ in range(levels - 1):
        m = out[-1]
        m = m[: m.shape[0] - m.shape[0] % 2, : m.shape[1] - m.shape[1] % 2]
        out.append(m[0::2, 0::2] | m[0::2, 1::2] | m[1::2, 0::2] | m[1::2, 1::2])  # 10x faster than .any(axis=(1, 3))
    return out


def _check_mask(mask, shape, where: str) -> np.ndarray | None:
    if mask is None:
        return None
    m = np.asarray(mask).astype(bool)
    if m.shape != tuple(shape):
        raise ValueError(f"{where}: mask shape {m.shape} does not match the image {tuple(shape)}")
    return m


def _select_points(score: np.ndarray, num_points: int) -> np.ndarray:
    """Flat indices of block-wise maxima of ``score`` (negative = unusable), about ``num_points``."""
    h, w = score.shape
    b = max(1, int(round(np.sqrt(h * w / max(num_points, 1)))))
    hb, wb = h // b, w // b
    blocks = score[: hb * b, : wb * b].reshape(hb, b, wb, b).transpose(0, 2, 1, 3).reshape(hb * wb, b * b)
    arg = blocks.argmax(axis=1)
    best = blocks[np.arange(len(arg)), arg]
    rows = np.arange(hb * wb) // wb * b + arg // b
    cols = np.arange(hb * wb) % wb * b + arg % b
    keep = best >= 0
    idx = rows[keep] * w + cols[keep]
    if len(idx) > 1.3 * num_points:  # b == 1 at coarse levels: keep the strongest gradients
        top = np.argpartition(-score.reshape(-1)[idx], num_points)[:num_points]
        idx = np.sort(idx[top])
    return idx


def prepare_reference(
    image: np.ndarray, depth: np.ndarray, K: np.ndarray, cfg: AlignConfig | None = None, exclude_mask=None
) -> AlignmentReference:
    """Precompute a keyframe: pyramids, gradients, selected points, their 3-D points and Jacobians.

    ``image`` RGB (H, W, 3) or gray, uint8 or float [0, 1]; ``depth`` (H, W) in depth units, 0 = invalid;
    ``exclude_mask`` (H, W) bool marks keyframe pixels never to use (e.g. its dynamic-object mask).
    """
    cfg = cfg or AlignConfig()
    K = _check_K(K, "prepare_reference")
    gray = to_gray(image, "prepare_reference: image")
    if depth is None:
        raise ValueError("prepare_reference: the keyframe needs a depth map (sensor or network)")
    d = clean_depth(depth, cfg.max_depth, "prepare_reference: depth")
    if d.shape != gray.shape:
        raise ValueError(f"prepare_reference: depth shape {d.shape} does not match the image {gray.shape}")
    d = np.where(d >= cfg.min_depth, d, np.float32(0))
    ex = _check_mask(exclude_mask, gray.shape, "prepare_reference: exclude_mask")

    grays = image_pyramid(gray, cfg.levels)
    depths = depth_pyramid(d, cfg.levels, cfg.depth_edge_ratio)
    Ks = intrinsics_pyramid(K, cfg.levels)
    exs = _pool_mask(ex, cfg.levels) if ex is not None else [None] * cfg.levels
    levels = []
    for lvl, (img, dep, Kl, exl) in enumerate(zip(grays, depths, Ks, exs)):
        h, w = img.shape
        gx, gy = image_gradients(img)
        _, _, usable = depth_gradients(dep, cfg.depth_edge_ratio)
        usable[[0, -1], :] = False  # one-sided gradients at the border
        usable[:, [0, -1]] = False
        if exl is not None:
            usable &= ~exl
        mag = np.sqrt(gx * gx + gy * gy)
        idx = _select_points(np.where(usable, mag, -1.0), max(int(round(cfg.num_points * cfg.coarse_points_factor**lvl)), 50))
        vv, uu = np.divmod(idx, w)
        z = dep.reshape(-1)[idx].astype(np.float32)
        fx, fy, cx, cy = Kl[0, 0], Kl[1, 1], Kl[0, 2], Kl[1, 2]
        X = backproject_pixels(uu, vv, z, Kl)
        gxs, gys = gx.reshape(-1)[idx], gy.reshape(-1)[idx]
        # d I(pi(X)) / dX = grad I · dpi/dX; then [c, X x c] is the derivative w.r.t. (v, w).
        iz = 1.0 / z
        c = np.stack(
            [gxs * fx * iz, gys * fy * iz, -(gxs * fx * X[:, 0] + gys * fy * X[:, 1]) * iz * iz], axis=1
        ).astype(np.float32)
        I_kf = img.reshape(-1)[idx].astype(np.float32)
        J = np.concatenate([c, _cross(X, c), -I_kf[:, None], -np.ones((len(idx), 1), np.float32)], axis=1)
        levels.append(
            ReferenceLevel(
                K=Kl,
                shape=(h, w),
                uv=np.stack([uu, vv], axis=1).astype(np.int32),
                points=X,
                intensity=I_kf,
                J_photo=J.astype(np.float32),
                photo_ok=mag.reshape(-1)[idx] >= cfg.grad_threshold,
            )
        )
    return AlignmentReference(K=K, shape=gray.shape, levels=levels, gray=gray, depth=d)


# --- current-frame side ----------------------------------------------------------------------------


@dataclass
class AlignmentFrame:
    """A current frame prepared for alignment: per level an (H, W, C) stack of intensity and, with
    depth, depth and its gradients (depth 0 where it is invalid or on a depth edge)."""

    K: np.ndarray
    shape: tuple[int, int]
    stacks: list[np.ndarray] = field(repr=False)
    has_depth: bool = False


def prepare_frame(image: np.ndarray, depth: np.ndarray | None, K: np.ndarray, cfg: AlignConfig | None = None) -> AlignmentFrame:
    """Precompute a current frame (once per frame, even when it is aligned to several keyframes)."""
    cfg = cfg or AlignConfig()
    K = _check_K(K, "prepare_frame")
    gray = to_gray(image, "prepare_frame: image")
    grays = image_pyramid(gray, cfg.levels)
    stacks = []
    if depth is not None and cfg.use_geometric:
        d = clean_depth(depth, cfg.max_depth, "prepare_frame: depth")
        if d.shape != gray.shape:
            raise ValueError(f"prepare_frame: depth shape {d.shape} does not match the image {gray.shape}")
        d = np.where(d >= cfg.min_depth, d, np.float32(0))
        for img, dep in zip(grays, depth_pyramid(d, cfg.levels, cfg.depth_edge_ratio)):
            gx, gy, usable = depth_gradients(dep, cfg.depth_edge_ratio)
            stacks.append(cv2.merge([img, np.where(usable, dep, np.float32(0)), gx, gy]))  # (H, W, 4)
        return AlignmentFrame(K=K, shape=gray.shape, stacks=stacks, has_depth=True)
    stacks = [np.ascontiguousarray(img[..., None]) for img in grays]
    return AlignmentFrame(K=K, shape=gray.shape, stacks=stacks, has_depth=False)


# --- residuals -------------------------------------------------------------------------------------


@dataclass
class Residuals:
    """Residuals and Jacobians of one level at one estimate, over all the level's N points.

    Masks say which points have each residual; elsewhere residuals are 0 and rows are finite, so
    weighted sums need no index selection (cheaper than gathering subsets at these sizes). Both
    terms live in one stacked vector (photometric rows first), so the normal equations are one
    product; the per-term fields are views of it.
    """

    valid: np.ndarray  # (N,) bool: projects inside the current frame, in front, not excluded
    m_photo: np.ndarray  # (N,) bool
    r_photo: np.ndarray  # (N,) float32
    J_photo: np.ndarray | None  # (N, 8): (v, w, a, b)
    m_geo: np.ndarray
    r_geo: np.ndarray
    J_geo: np.ndarray | None
    m: np.ndarray = field(repr=False, default=None)  # (2N,) bool: m_photo then m_geo
    r: np.ndarray = field(repr=False, default=None)  # (2N,) float32
    J: np.ndarray | None = field(repr=False, default=None)  # (2N, 8) float32 (zero rows for an unused term)


_POSE_COLS = np.array([1, 1, 1, 1, 1, 1, 0, 0], np.float32)


def evaluate_residuals(
    level: ReferenceLevel,
    stack: np.ndarray,
    T_cur_kf: np.ndarray,
    brightness: tuple[float, float],
    cfg: AlignConfig,
    exclude: np.ndarray | None = None,
    with_jacobians: bool = True,
) -> Residuals:
    """Photometric and geometric residuals of a reference level against a current-frame stack.

    Public for tests and diagnostics (the information-matrix test differentiates it numerically).
    ``cfg.backend`` picks the compiled kernel or the numpy reference (same outputs).
    """
    if _compiled(cfg):
        return _evaluate_residuals_numba(level, stack, T_cur_kf, brightness, cfg, exclude, with_jacobians)
    return _evaluate_residuals_numpy(level, stack, T_cur_kf, brightness, cfg, exclude, with_jacobians)


_KERNELS = None  # the kernels module once imported; False when numba cannot be imported


def _kernels():
    """vo.align.kernels, imported at the first compiled alignment (numba takes ~0.3 s to import).
    Says so when the kernels are not compiled yet (the first run on a machine: ~25 s on 2 cores)."""
    global _KERNELS
    if _KERNELS is None:
        from vo.align import kernels

        if not kernels.is_compiled():
            logging.getLogger(__name__).warning(
                "vo.align: compiling the direct aligner's kernels (first use on this machine only, "
                "~25 s on 2 cores; cached in %s)", kernels.cache_dir()
            )
        _KERNELS = kernels
    return _KERNELS


def _compiled(cfg: AlignConfig) -> bool:
    """Use the compiled kernels? (backend "numba" and numba importable; otherwise the numpy
    reference, with one warning: same results, ~2.5x slower.)"""
    global _KERNELS
    if cfg.backend != "numba" or _KERNELS is False:
        return False
    if _KERNELS is None:
        try:
            _kernels()
        except ImportError as exc:
            logging.getLogger(__name__).warning(
                "vo.align: numba cannot be imported (%s): the direct aligner runs its numpy version "
                "(same results, slower; pip install numba, or set align.direct.backend=numpy)", exc
            )
            _KERNELS = False
            return False
    return True


_WARM = False


def warm_up(cfg: AlignConfig | None = None) -> None:
    """Compile (the first use on a machine, ~25 s) or load (~0.5 s) the kernels now, by aligning a
    tiny synthetic pair: the VO loop calls it before its first frame, so no frame's timing pays."""
    global _WARM
    cfg = cfg or AlignConfig()
    if _WARM or not _compiled(cfg):
        return
    v, u = np.mgrid[0:32, 0:32].astype(np.float32)
    image = 0.5 + 0.25 * np.sin(u / 3.0) * np.cos(v / 4.0)
    depth = 2.0 + 0.01 * u
    K = np.array([[30.0, 0.0, 15.5], [0.0, 30.0, 15.5], [0.0, 0.0, 1.0]])
    small = AlignConfig(levels=1, iterations=(2,), num_points=200, backend=cfg.backend)
    ref = prepare_reference(image, depth, K, small)
    align_prepared(ref, prepare_frame(image, depth, K, small), np.eye(4), small)
    _WARM = True


def _terms(cfg: AlignConfig, stack: np.ndarray) -> tuple[bool, bool]:
    """(photometric, geometric) residuals used against this current-frame stack (geometric needs its depth)."""
    return cfg.use_photometric, bool(cfg.use_geometric and stack.shape[2] > 1)


_NO_EXCLUDE = np.zeros((0, 0), bool)
_NO_JACOBIAN = np.zeros((8, 0), np.float32)


def _residuals_view(m: np.ndarray, r: np.ndarray, J: np.ndarray | None, valid: np.ndarray, use_photo, use_geo) -> Residuals:
    n = len(valid)
    return Residuals(
        valid,
        m[:n],
        r[:n],
        J[:n] if (J is not None and use_photo) else None,
        m[n:],
        r[n:],
        J[n:] if (J is not None and use_geo) else None,
        m,
        r,
        J,
    )


def _evaluate_residuals_numba(level, stack, T_cur_kf, brightness, cfg, exclude, with_jacobians) -> Residuals:
    K = level.K
    R = np.ascontiguousarray(T_cur_kf[:3, :3], dtype=np.float64)
    n = len(level.points)
    use_photo, use_geo = _terms(cfg, stack)
    valid = np.empty(n, bool)
    m = np.empty(2 * n, bool)
    r = np.empty(2 * n, np.float32)
    JT = np.empty((8, 2 * n), np.float32) if with_jacobians else _NO_JACOBIAN  # the kernels' layout
    _kernels().residuals_kernel(
        level.points, level.intensity, level.J_photo, level.photo_ok, stack,
        K @ R, K @ np.asarray(T_cur_kf[:3, 3], dtype=np.float64), R,
        float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
        float(brightness[0]), float(brightness[1]), 0.5 * cfg.min_depth,
        _NO_EXCLUDE if exclude is None else np.ascontiguousarray(exclude, dtype=bool),
        use_photo, use_geo, with_jacobians,
        valid, m, r, JT,
    )  # fmt: skip
    return _residuals_view(m, r, JT.T if with_jacobians else None, valid, use_photo, use_geo)


def _evaluate_residuals_numpy(level, stack, T_cur_kf, brightness, cfg, exclude, with_jacobians) -> Residuals:
    K = level.K
    R = T_cur_kf[:3, :3]
    X = level.points
    n = len(X)
    # K (R X + t) in one product: (u z, v z, z)
    q = X @ (K @ R).astype(np.float32).T + (K @ T_cur_kf[:3, 3]).astype(np.float32)
    z = q[:, 2]
    front = z > 0.5 * cfg.min_depth
    zs = np.where(front, z, np.float32(1))  # safe divisor; points behind are masked out
    iz = 1.0 / zs
    fx, fy, cx, cy = np.float32(K[0, 0]), np.float32(K[1, 1]), np.float32(K[0, 2]), np.float32(K[1, 2])
    u = q[:, 0] * iz
    v = q[:, 1] * iz
    corners, wts, inside = bilinear_gather(stack, u, v)
    valid = inside & front
    if exclude is not None:
        eh, ew = exclude.shape
        ui = np.clip(np.rint(u), 0, ew - 1).astype(np.int32)
        vi = np.clip(np.rint(v), 0, eh - 1).astype(np.int32)
        valid &= ~np.take(exclude.reshape(-1), vi * ew + ui)
    vals = np.einsum("nkc,nk->nc", corners, wts)
    a, b = brightness
    m = np.zeros(2 * n, bool)
    r = np.zeros(2 * n, np.float32)
    J = np.empty((2 * n, 8), np.float32) if with_jacobians else None
    use_photo, use_geo = _terms(cfg, stack)

    if use_photo:
        m_photo = np.logical_and(valid, level.photo_ok, out=m[:n])
        np.copyto(r[:n], vals[:, 0] - (np.float32(a) * level.intensity + np.float32(b)), where=m_photo)
        if with_jacobians:
            # inverse-compositional pose columns scale with the gain a; brightness columns do not
            np.multiply(level.J_photo, _POSE_COLS * np.float32(a - 1) + 1, out=J[:n])
    elif with_jacobians:
        J[:n] = 0

    if use_geo:
        d4 = corners[:, :, 1]  # four usable neighbours (min of 4 columns: a reduce over axis 1 is 10x slower)
        m_geo = np.logical_and(valid, np.minimum(np.minimum(d4[:, 0], d4[:, 1]), np.minimum(d4[:, 2], d4[:, 3])) > 0, out=m[n:])
        dc = vals[:, 1]
        ssum = dc + zs
        np.copyto(r[n:], (dc - zs) / ssum, where=m_geo)
        if with_jacobians:
            gu, gv = vals[:, 2], vals[:, 3]
            # d r / d Y = (2 z · dD_cur(q)/dY - 2 D_cur(q) · e_z) / (D_cur + z)^2
            inv = 2.0 / (ssum * ssum)
            k = zs * inv
            kz = k * iz
            dr_dY = np.empty((n, 3), np.float32)
            dr_dY[:, 0] = gu * fx * kz
            dr_dY[:, 1] = gv * fy * kz
            dr_dY[:, 2] = -(gu * (u - cx) + gv * (v - cy)) * kz - dc * inv  # fx Y_x / z = u - cx
            c = dr_dY @ R.astype(np.float32)  # chain through Y = R (X + v + w x X) + t
            Jg = J[n:]
            Jg[:, :3] = c
            Jg[:, 3] = X[:, 1] * c[:, 2] - X[:, 2] * c[:, 1]  # X x c
            Jg[:, 4] = X[:, 2] * c[:, 0] - X[:, 0] * c[:, 2]
            Jg[:, 5] = X[:, 0] * c[:, 1] - X[:, 1] * c[:, 0]
            Jg[:, 6:] = 0
    elif with_jacobians:
        J[n:] = 0

    return _residuals_view(m, r, J, valid, use_photo, use_geo)


def _abs_median(r: np.ndarray) -> float:
    """Median of |r| by one partition (np.median's overhead is a tenth of an alignment here)."""
    a = np.abs(r)
    k = len(a) // 2
    return float(np.partition(a, k)[k])


def _robust_scale(r: np.ndarray, floor: float) -> float:
    if len(r) == 0:
        return floor
    return max(1.4826 * _abs_median(r), floor)


@dataclass
class Scales:
    photo: float
    geo: float


def robust_scales(res: Residuals, cfg: AlignConfig) -> Scales:
    """Robust scales (1.4826 MAD, floored) of the photometric and geometric residuals."""
    return Scales(
        _robust_scale(res.r_photo[res.m_photo], cfg.min_sigma_photometric),
        _robust_scale(res.r_geo[res.m_geo], cfg.min_sigma_geometric),
    )


def _count(res: Residuals) -> int:
    return int(np.count_nonzero(res.m))


def brightness_prior_weight(res: Residuals, sc: Scales, cfg: AlignConfig) -> float:
    """Weight of the prior pulling (a, b) to (1, 0), in the units of the normal equations."""
    return cfg.brightness_prior * int(np.count_nonzero(res.m_photo)) / sc.photo**2


def _robust_terms(res: Residuals, sc: Scales, ab, cfg: AlignConfig, n_points: int, weights: bool = True):
    """(cost, w): the robust cost the normal equations minimise, divided by the level's point count,
    and (when ``weights``) the per-row weights of the normal equations (2N,): IRLS weight x term
    weight / scale^2, 0 where a row has no residual. One pass over the stacked residuals."""
    n = len(res.r_photo)
    inv = np.empty(2 * n, np.float32)
    inv[:n] = 1.0 / sc.photo
    inv[n:] = 1.0 / sc.geo
    x = res.r * inv  # residuals are 0 where a row is unused, so rho(x) = 0 there
    tw = np.empty(2 * n, np.float32)
    tw[:n] = cfg.photometric_weight
    tw[n:] = cfg.geometric_weight
    if cfg.robust_loss == "cauchy":
        s = x * x * np.float32(1.0 / cfg.cauchy_c**2)
        cost = 0.5 * cfg.cauchy_c**2 * float(np.dot(tw, np.log1p(s)))
        w = (1.0 / (1.0 + s)) if weights else None
    elif cfg.robust_loss == "huber":
        k = np.float32(cfg.huber_k)
        ax = np.abs(x)
        small = ax <= k
        cost = float(np.dot(tw, np.where(small, 0.5 * x * x, k * (ax - 0.5 * k))))
        w = np.where(small, np.float32(1), k / np.maximum(ax, np.float32(1e-12))) if weights else None
    else:
        c = cfg.tukey_c
        t = np.clip(1.0 - x * x * np.float32(1.0 / c**2), 0.0, None)
        cost = (c * c / 6.0) * float(np.dot(tw, 1.0 - t * t * t))
        w = t * t if weights else None
    cost += _brightness_prior_cost(res, sc, ab, cfg)
    if w is not None:
        w = (w * (tw * inv * inv)).astype(np.float32) * res.m
    return cost / max(n_points, 1), w


def _loss_constant(cfg: AlignConfig) -> float:
    return {"cauchy": cfg.cauchy_c, "huber": cfg.huber_k, "tukey": cfg.tukey_c}[cfg.robust_loss]


def _brightness_prior_cost(res: Residuals, sc: Scales, ab, cfg: AlignConfig) -> float:
    if cfg.affine_brightness and res.m_photo.any():
        a, b = ab
        return 0.5 * brightness_prior_weight(res, sc, cfg) * ((a - 1.0) ** 2 + b * b)
    return 0.0


def _kernel_args(res: Residuals, sc: Scales, cfg: AlignConfig) -> tuple:
    return (
        res.m, res.r, len(res.r_photo), 1.0 / sc.photo, 1.0 / sc.geo,
        float(cfg.photometric_weight), float(cfg.geometric_weight),
        _kernels().LOSS_CODES[cfg.robust_loss], float(_loss_constant(cfg)),
    )  # fmt: skip


def _cost(res: Residuals, sc: Scales, brightness, cfg: AlignConfig, n_points: int) -> float:
    """The robust cost the normal equations minimise, divided by the level's point count."""
    if _compiled(cfg):
        m, r, n, *rest = _kernel_args(res, sc, cfg)
        cost = _kernels().robust_cost_kernel(m, r, n, *rest) + _brightness_prior_cost(res, sc, brightness, cfg)
        return cost / max(n_points, 1)
    return _robust_terms(res, sc, brightness, cfg, n_points, weights=False)[0]


def _system(res: Residuals, sc: Scales, brightness, cfg: AlignConfig, n_points: int) -> tuple[float, np.ndarray, np.ndarray]:
    """(cost as ``_cost``, H, g as ``_normal_equations``) at one estimate: one pass with the kernel."""
    if _compiled(cfg):
        H = np.empty((8, 8))
        g = np.empty(8)
        m, r, n, *rest = _kernel_args(res, sc, cfg)
        JT = np.ascontiguousarray(res.J.T)  # no copy for the kernel's own residuals
        cost = _kernels().robust_system_kernel(m, r, JT, n, *rest, H, g, np.empty(2 * n, np.float32))
        cost += _brightness_prior_cost(res, sc, brightness, cfg)
        _add_brightness_prior(H, g, res, sc, brightness, cfg)
        return cost / max(n_points, 1), H, g
    cost, w = _robust_terms(res, sc, brightness, cfg, n_points)
    H, g = _normal_equations(res, sc, brightness, cfg, w)
    return cost, H, g


def residual_weights(res: Residuals, sc: Scales, cfg: AlignConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per-point weights (photometric, geometric) of the normal equations: robust IRLS weight x
    term weight / scale^2, 0 where a point has no such residual. Public for tests and diagnostics."""
    w = _robust_terms(res, sc, (1.0, 0.0), cfg, 1)[1]
    n = len(res.r_photo)
    return w[:n], w[n:]


def _normal_equations(res: Residuals, sc: Scales, brightness, cfg: AlignConfig, w: np.ndarray | None = None):
    """Robustly weighted Gauss-Newton system H (8x8), g (8,), in units of the normalised residuals
    (the numpy reference; ``_system`` dispatches); ``w``: the row weights of ``_robust_terms`` when
    already computed."""
    if w is None:
        w = _robust_terms(res, sc, brightness, cfg, 1)[1]
    Jw = res.J * w[:, None]
    H = (Jw.T @ res.J).astype(np.float64)
    g = (Jw.T @ res.r).astype(np.float64)
    _add_brightness_prior(H, g, res, sc, brightness, cfg)
    return H, g


def _add_brightness_prior(H: np.ndarray, g: np.ndarray, res: Residuals, sc: Scales, brightness, cfg: AlignConfig) -> None:
    """The prior on (a, b) in place; without affine brightness (or photometric rows) they stay fixed."""
    n_photo = int(np.count_nonzero(res.m_photo))
    if n_photo and cfg.affine_brightness:
        a, b = brightness
        lam = brightness_prior_weight(res, sc, cfg)
        H[6, 6] += lam
        H[7, 7] += lam
        g[6] += lam * (a - 1.0)
        g[7] += lam * b
    if not cfg.affine_brightness or n_photo == 0:
        H[6:, :] = 0
        H[:, 6:] = 0
        g[6:] = 0
        H[6, 6] = H[7, 7] = 1.0  # keeps the system regular; (a, b) stay fixed


def _inliers(res: Residuals, sc: Scales, cfg: AlignConfig) -> tuple[np.ndarray, np.ndarray]:
    """(inlier, outlier) bool arrays over the level's points; points without residuals are neither."""
    has = res.m_photo | res.m_geo
    bad = (res.m_photo & (np.abs(res.r_photo) > cfg.inlier_sigma * sc.photo)) | (
        res.m_geo & (np.abs(res.r_geo) > cfg.inlier_sigma * sc.geo)
    )
    return has & ~bad, has & bad


# --- the solver ------------------------------------------------------------------------------------


def align(
    reference: AlignmentReference,
    image_cur: np.ndarray,
    depth_cur: np.ndarray | None,
    K: np.ndarray,
    T_kf_cur_init: np.ndarray,
    cfg: AlignConfig | None = None,
    exclude_mask: np.ndarray | None = None,
    brightness_init: tuple[float, float] | None = None,
) -> AlignResult:
    """Align a current frame (RGB or gray image, optional depth) to a prepared keyframe.

    ``exclude_mask`` (H, W) bool is in the *current* frame's pixels (e.g. its dynamic mask): keyframe
    points projecting there are ignored. Keyframe-side exclusions go to ``prepare_reference``.
    """
    cfg = cfg or AlignConfig()
    frame = _LAST_FRAME.get(image_cur, depth_cur, K, cfg)
    return align_prepared(reference, frame, T_kf_cur_init, cfg, exclude_mask, brightness_init)


class _FrameCache:
    """The last prepared frame: the VO loop aligns one frame several times (a second opinion, a
    re-alignment with its mask, covisibility edges to other keyframes), and preparing it is a tenth
    of an alignment. A hit needs equal contents (compared against private copies, so arrays changed
    in place are noticed), equal K and preparation settings, and at least as many levels."""

    def __init__(self):
        self._entry = None

    @staticmethod
    def _key(cfg: AlignConfig, has_depth: bool):
        return (has_depth and cfg.use_geometric, cfg.min_depth, cfg.max_depth, cfg.depth_edge_ratio)

    def get(self, image, depth, K, cfg: AlignConfig) -> AlignmentFrame:
        img = np.asarray(image)
        dep = None if depth is None else np.asarray(depth)
        key = self._key(cfg, dep is not None)
        e = self._entry
        if (
            e is not None
            and e[0] == key
            and len(e[4].stacks) >= cfg.levels
            and np.array_equal(e[3], np.asarray(K, dtype=np.float64))
            and e[1].shape == img.shape and e[1].dtype == img.dtype and np.array_equal(e[1], img)
            and ((dep is None and e[2] is None) or (dep is not None and e[2] is not None and e[2].shape == dep.shape
                                                    and np.array_equal(e[2], dep, equal_nan=dep.dtype.kind == "f")))
        ):
            return e[4]
        frame = prepare_frame(img, dep, K, cfg)
        self._entry = (key, img.copy(), None if dep is None else dep.copy(), np.array(K, dtype=np.float64), frame)
        return frame


_LAST_FRAME = _FrameCache()


@dataclass
class LevelSolve:
    """The outcome of Levenberg-Marquardt on one pyramid level."""

    T_cur_kf: np.ndarray
    brightness: np.ndarray  # (a, b)
    residuals: Residuals | None  # at the final estimate (None when the level had too few points)
    scales: Scales | None
    iterations: int
    status: Literal["converged", "max_iterations", "too_few_pixels", "no_descent", "not_finite"]


def solve_level(
    ref_l: ReferenceLevel,
    stack: np.ndarray,
    T_cur_kf: np.ndarray,
    brightness: np.ndarray,
    cfg: AlignConfig,
    iterations: int,
    exclude: np.ndarray | None = None,
    level: int = 0,
) -> LevelSolve:
    """Levenberg-Marquardt on one level from (T_cur_kf, brightness).

    Status: "converged" (a step below the tolerances), "max_iterations", "too_few_pixels" (fewer
    than ``cfg.min_level_points`` residuals at the start), "no_descent" (lambda passed
    ``lm_lambda_max``: no step lowers the cost), "not_finite" (a singular or non-finite system).
    """
    if _compiled(cfg):
        return _solve_level_numba(ref_l, stack, T_cur_kf, brightness, cfg, iterations, exclude, level)
    n_points = len(ref_l.points)
    T, ab = T_cur_kf, np.asarray(brightness, dtype=np.float64)
    res = evaluate_residuals(ref_l, stack, T, tuple(ab), cfg, exclude)
    if _count(res) < cfg.min_level_points:
        return LevelSolve(T, ab, None, None, 0, "too_few_pixels")
    sc = robust_scales(res, cfg)
    cost, H, g = _system(res, sc, ab, cfg, n_points)
    lam = cfg.lm_lambda_init
    done = 0
    f = cfg.coarse_step_tol_factor ** level
    tol_t, tol_r = cfg.step_tol_translation * f, cfg.step_tol_rotation * f
    for _ in range(iterations):
        done += 1
        Hd = H + lam * np.diag(np.diag(H)) + 1e-12 * np.eye(8)
        try:
            step = -np.linalg.solve(Hd, g)
        except np.linalg.LinAlgError:
            return LevelSolve(T, ab, res, sc, done, "not_finite")
        if not np.all(np.isfinite(step)):
            return LevelSolve(T, ab, res, sc, done, "not_finite")
        small = np.linalg.norm(step[:3]) < tol_t and np.linalg.norm(step[3:6]) < tol_r
        T_new = T @ se3_retract(step[:3], step[3:6])
        ab_new = ab + step[6:] if cfg.affine_brightness else ab
        res_new = evaluate_residuals(ref_l, stack, T_new, tuple(ab_new), cfg, exclude)
        ok_new = _count(res_new) >= cfg.min_level_points
        cost_new = _cost(res_new, sc, ab_new, cfg, n_points) if ok_new else np.inf
        if cost_new <= cost:
            T, ab, res = T_new, ab_new, res_new
            sc = robust_scales(res, cfg)
            cost, H, g = _system(res, sc, ab, cfg, n_points)
            lam = max(lam * cfg.lm_lambda_decrease, cfg.lm_lambda_min)
            if small:
                return LevelSolve(T, ab, res, sc, done, "converged")
        elif small:
            # a negligible step that does not lower the cost (float32 rounding): at the minimum
            return LevelSolve(T, ab, res, sc, done, "converged")
        else:
            lam *= cfg.lm_lambda_increase
            if lam > cfg.lm_lambda_max:
                return LevelSolve(T, ab, res, sc, done, "no_descent")
    return LevelSolve(T, ab, res, sc, done, "max_iterations")


def _solve_level_numba(ref_l, stack, T_cur_kf, brightness, cfg: AlignConfig, iterations: int, exclude, level: int) -> LevelSolve:
    """``solve_level`` by ``kernels.solve_level_kernel`` (the same loop, compiled whole)."""
    k = _kernels()
    n = len(ref_l.points)
    valid = np.empty((2, n), bool)
    m = np.empty((2, 2 * n), bool)
    r = np.empty((2, 2 * n), np.float32)
    JT = np.empty((2, 8, 2 * n), np.float32)
    T_out = np.empty((4, 4))
    ab_out = np.empty(2)
    scales = np.empty(2)
    f = cfg.coarse_step_tol_factor**level
    use_photo, use_geo = _terms(cfg, stack)
    status, done, i = k.solve_level_kernel(
        ref_l.points, ref_l.intensity, ref_l.J_photo, ref_l.photo_ok, stack, np.ascontiguousarray(ref_l.K, dtype=np.float64),
        np.ascontiguousarray(T_cur_kf, dtype=np.float64), np.asarray(brightness, dtype=np.float64).copy(),
        0.5 * cfg.min_depth, _NO_EXCLUDE if exclude is None else np.ascontiguousarray(exclude, dtype=bool),
        use_photo, use_geo,
        cfg.affine_brightness, float(cfg.brightness_prior), float(cfg.min_sigma_photometric), float(cfg.min_sigma_geometric),
        float(cfg.photometric_weight), float(cfg.geometric_weight), k.LOSS_CODES[cfg.robust_loss], float(_loss_constant(cfg)),
        float(cfg.lm_lambda_init), float(cfg.lm_lambda_max), float(cfg.lm_lambda_min),
        float(cfg.lm_lambda_decrease), float(cfg.lm_lambda_increase),
        int(iterations), int(cfg.min_level_points), cfg.step_tol_translation * f, cfg.step_tol_rotation * f,
        valid, m, r, JT, T_out, ab_out, scales,
    )  # fmt: skip
    name = k.STATUS_NAMES[status]
    if name == "too_few_pixels":
        return LevelSolve(T_out, ab_out, None, None, 0, name)
    res = _residuals_view(m[i], r[i], JT[i].T, valid[i], use_photo, use_geo)
    return LevelSolve(T_out, ab_out, res, Scales(float(scales[0]), float(scales[1])), int(done), name)


def _quality_gate(
    res: Residuals, sc: Scales, ab: np.ndarray, T_kf_cur: np.ndarray, T_init: np.ndarray, cfg: AlignConfig
) -> tuple[str | None, dict, np.ndarray, np.ndarray]:
    """Statistics of the finest level at the final estimate and the first test they fail (None: pass).

    Returns (reason, stats for ``AlignResult``, inlier and outlier bool arrays over the points).
    """
    n_points = len(res.valid)
    valid_ratio = float(res.valid.mean()) if n_points else 0.0
    inl, outl = _inliers(res, sc, cfg)
    n_in = int(inl.sum())
    n_used = n_in + int(outl.sum())
    inlier_ratio = n_in / max(n_used, 1)
    r_photo_in = res.r_photo[res.m_photo & inl]
    r_geo_in = res.r_geo[res.m_geo & inl]
    stats = dict(
        inlier_ratio=inlier_ratio,
        valid_ratio=valid_ratio,
        photometric_rms=float(np.sqrt(np.mean(r_photo_in**2))) if len(r_photo_in) else float("nan"),
        geometric_rms=float(np.sqrt(np.mean(r_geo_in**2))) if len(r_geo_in) else float("nan"),
        num_points=n_used,
        brightness=(float(ab[0]), float(ab[1])),
    )
    reason = None
    lo, hi = cfg.brightness_gain_range
    if not (np.all(np.isfinite(T_kf_cur)) and np.all(np.isfinite(ab))):
        reason = "not_finite"
    elif n_used < cfg.min_valid_points or valid_ratio < cfg.min_valid_ratio:
        reason = "too_few_pixels"
    else:
        dt, dr = pose_error(T_kf_cur, T_init)
        if dt > cfg.max_translation_change or dr > cfg.max_rotation_change_deg or not (lo <= ab[0] <= hi):
            reason = "diverged"
        elif (res.m_photo.any() and _abs_median(res.r_photo[res.m_photo]) > cfg.max_photometric_median) or (
            res.m_geo.any() and _abs_median(res.r_geo[res.m_geo]) > cfg.max_geometric_median
        ):
            reason = "high_residual"
        elif inlier_ratio < cfg.min_inlier_ratio:
            reason = "low_inliers"
    return reason, stats, inl, outl


def alignment_information(res: Residuals, sc: Scales, ab: np.ndarray, T_kf_cur: np.ndarray, cfg: AlignConfig) -> np.ndarray:
    """Gauss-Newton information of the pose at the final estimate, the brightness parameters
    marginalised (Schur complement), in GTSAM's convention and scaled by ``information_scale``."""
    H = _system(res, sc, ab, cfg, 1)[1]
    Hpp, Hpa, Haa = H[:6, :6], H[:6, 6:], H[6:, 6:]
    info_left = Hpp - Hpa @ np.linalg.solve(Haa, Hpa.T) if cfg.affine_brightness else Hpp
    return cfg.information_scale * information_left_to_gtsam(info_left, T_kf_cur, order="vw")


def _point_masks(level0: ReferenceLevel, shape: tuple[int, int], *selections: np.ndarray) -> list[np.ndarray]:
    """Full-resolution keyframe-pixel masks of subsets of the finest level's points."""
    out = []
    for sel in selections:
        m = np.zeros(shape, bool)
        m[level0.uv[sel, 1], level0.uv[sel, 0]] = True
        out.append(m)
    return out


def align_prepared(
    reference: AlignmentReference,
    frame: AlignmentFrame,
    T_kf_cur_init: np.ndarray,
    cfg: AlignConfig | None = None,
    exclude_mask: np.ndarray | None = None,
    brightness_init: tuple[float, float] | None = None,
) -> AlignResult:
    """``align`` for a frame already passed through ``prepare_frame``.

    Coarse to fine: each level starts where the coarser one ended (a coarse level with too few
    points is skipped); the finest level's outcome decides. Its own failure (too few points, no
    descent, a singular system) fails the alignment, then the quality gate, then the information.
    """
    cfg = cfg or AlignConfig()
    t0 = time.perf_counter()
    T_init = np.asarray(T_kf_cur_init, dtype=np.float64)
    if T_init.shape != (4, 4):
        raise ValueError(f"align: T_kf_cur_init must be (4, 4), got {T_init.shape}")
    if frame.shape != reference.shape:
        raise ValueError(f"align: current frame {frame.shape} and keyframe {reference.shape} differ in size")
    if len(frame.stacks) < cfg.levels or len(reference.levels) < cfg.levels:
        raise ValueError("align: reference/frame were prepared with fewer pyramid levels than cfg.levels")

    def fail(reason, **kw):
        return failed_result(T_init, reason, "direct", time_ms=1e3 * (time.perf_counter() - t0), **kw)

    if not np.all(np.isfinite(T_init)):
        return fail("not_finite")
    ex = _check_mask(exclude_mask, frame.shape, "align: exclude_mask")
    exs = _pool_mask(ex, cfg.levels) if ex is not None else [None] * cfg.levels

    T = invert_se3(T_init)  # T_cur_kf: the warp direction of the residuals
    ab = np.array(brightness_init if (brightness_init and cfg.affine_brightness) else (1.0, 0.0), dtype=np.float64)
    total_iters = 0
    n_points = len(reference.levels[0].points)
    for lvl in range(cfg.levels - 1, -1, -1):
        out = solve_level(reference.levels[lvl], frame.stacks[lvl], T, ab, cfg, cfg.iterations[lvl], exs[lvl], lvl)
        total_iters += out.iterations
        if out.status == "too_few_pixels" and lvl > 0:
            continue  # too little overlap at this coarse level: the finer ones decide
        if out.status in ("too_few_pixels", "no_descent", "not_finite"):
            return fail(out.status, iterations=total_iters, num_points=n_points)
        T, ab = out.T_cur_kf, out.brightness
    res, sc = out.residuals, out.scales  # the finest level's, at the final estimate

    T_kf_cur = invert_se3(T)
    reason, stats, inl, outl = _quality_gate(res, sc, ab, T_kf_cur, T_init, cfg)
    stats["iterations"] = total_iters
    if reason is not None:
        return fail(reason, **stats)
    information = alignment_information(res, sc, ab, T_kf_cur, cfg)
    if not np.all(np.isfinite(information)):
        return fail("not_finite", **stats)
    inlier_mask, outlier_mask = _point_masks(reference.levels[0], reference.shape, inl, outl)
    return AlignResult(
        T_kf_cur=T_kf_cur,
        information=information,
        success=True,
        reason="ok" if out.status == "converged" else "max_iterations",
        method="direct",
        time_ms=1e3 * (time.perf_counter() - t0),
        inlier_mask=inlier_mask,
        outlier_mask=outlier_mask,
        **stats,
    )
