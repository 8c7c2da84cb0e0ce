"""Umeyama alignment of two point sets: the least-squares SE(3) or Sim(3) taking one onto the other.

Umeyama, "Least-squares estimation of transformation parameters between two point patterns",
IEEE PAMI 1991. Same equations (and the same degeneracy test) as evo's
``evo.core.geometry.umeyama_alignment``, so the ATE numbers agree with evo's; vectorised instead
of evo's per-point loop.
"""

from __future__ import annotations

import numpy as np

from sequences.errors import SequenceError


def umeyama_alignment(
    src: np.ndarray, dst: np.ndarray, with_scale: bool = False
) -> tuple[np.ndarray, np.ndarray, float]:
    """(R, t, s) minimising sum |dst_i - (s R src_i + t)|^2.

    ``src`` and ``dst`` are (m, N) (m = dimension, usually 3), column i of one registered to column
    i of the other. Without ``with_scale`` s is 1. Raises ``SequenceError`` when the points are
    degenerate (fewer than m-1 non-zero singular values of the cross-covariance: e.g. all points
    collinear or identical), where no unique rotation exists.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.ndim != 2 or src.shape != dst.shape:
        raise ValueError(f"umeyama_alignment: expected two (m, N) arrays of equal shape, got {src.shape} and {dst.shape}")
    m, n = src.shape
    if n == 0:
        raise SequenceError("umeyama_alignment: no points to align")
    mean_src = src.mean(axis=1)
    mean_dst = dst.mean(axis=1)
    src_c = src - mean_src[:, None]
    dst_c = dst - mean_dst[:, None]
    var_src = np.sum(src_c**2) / n  # eq. 36
    cov = dst_c @ src_c.T / n  # eq. 38
    u, d, vt = np.linalg.svd(cov)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < m - 1:
        raise SequenceError(
            f"Umeyama alignment is degenerate: the {n} matched positions span less than {m - 1} "
            "dimensions (e.g. all collinear or a standing camera); no unique rotation exists"
        )
    S = np.eye(m)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        S[m - 1, m - 1] = -1.0  # a rotation, not a reflection
    R = u @ S @ vt  # eq. 40
    s = float(np.trace(np.diag(d) @ S) / var_src) if with_scale else 1.0  # eq. 42
    t = mean_dst - s * (R @ mean_src)  # eq. 41
    return R, t, s


def sim3_matrix(R: np.ndarray, t: np.ndarray, s: float = 1.0) -> np.ndarray:
    """The 4x4 similarity [[s R, t], [0, 1]] mapping p to s R p + t."""
    T = np.eye(4)
    T[:3, :3] = s * np.asarray(R)
    T[:3, 3] = np.asarray(t).reshape(3)
    return T
