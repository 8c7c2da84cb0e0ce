"""The result every frame aligner returns, and the SE(3) algebra that maps its uncertainty to GTSAM.

Conventions:
- ``T_kf_cur`` maps points of the current frame into the keyframe (``depth.geometry``'s ``T_a_b``).
- ``information`` is the 6x6 inverse covariance of ``T_kf_cur`` in GTSAM's Pose3 convention, ready
  for ``gtsam.BetweenFactorPose3(kf, cur, Pose3(T_kf_cur), noiseModel.Gaussian.Information(info))``:
  tangent order (rotation, translation) and right perturbation ``T = T_kf_cur · Exp(xi)``.
- Aligners estimate their uncertainty in their own parametrisation (the direct aligner: a left
  perturbation ``T = exp(eps) · T_kf_cur`` with eps = (v, w); Open3D: the same left perturbation with
  eps = (w, v)). ``information_left_to_gtsam`` converts with the adjoint: exp(eps)·T = T·Exp(Ad_{T^-1} eps),
  so Lambda_right = Ad_T^T · Lambda_left · Ad_T. tests/vo/test_align_result.py checks it against GTSAM.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

# Why an alignment ended. success=True results carry "ok" or "max_iterations" (usable, but the finest
# level ran out of iterations before the step became negligible).
REASONS = (
    "ok",
    "max_iterations",
    "too_few_pixels",
    "diverged",
    "high_residual",
    "low_inliers",
    "not_finite",
    "no_descent",  # Levenberg-Marquardt's damping passed its maximum: no step lowered the cost
    "no_keyframe",
)


@dataclass
class AlignResult:
    T_kf_cur: np.ndarray  # (4, 4) float64; the initial guess when success is False
    information: np.ndarray  # (6, 6) float64, GTSAM Pose3 order (rot, trans), right perturbation
    success: bool
    reason: str  # one of REASONS
    inlier_ratio: float = 0.0  # inliers / valid residual points (finest level; open3d: its fitness)
    valid_ratio: float = 0.0  # points that project validly into the current frame / points tried
    photometric_rms: float = float("nan")  # over inliers, intensity in [0, 1] after brightness fit
    geometric_rms: float = float("nan")  # over inliers, relative depth residual (open3d: its inlier_rmse)
    iterations: int = 0  # Gauss-Newton iterations over all levels
    num_points: int = 0  # residual points used at the finest level
    brightness: tuple[float, float] = (1.0, 0.0)  # (a, b): I_cur ~ a * I_kf + b
    method: str = ""  # "direct" or "open3d"
    time_ms: float = 0.0
    # Keyframe-pixel masks at full resolution (direct aligner only): selected points that were
    # inliers / outliers at the final estimate. For the dynamic mask and logging.
    inlier_mask: np.ndarray | None = field(default=None, repr=False)
    outlier_mask: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self):
        self.T_kf_cur = np.asarray(self.T_kf_cur, dtype=np.float64)
        self.information = np.asarray(self.information, dtype=np.float64)
        if self.T_kf_cur.shape != (4, 4) or self.information.shape != (6, 6):
            raise ValueError(
                f"AlignResult needs T_kf_cur (4, 4) and information (6, 6), got "
                f"{self.T_kf_cur.shape} and {self.information.shape}"
            )
        if self.reason not in REASONS:
            raise ValueError(f"unknown AlignResult reason {self.reason!r} (known: {', '.join(REASONS)})")

    @property
    def T_cur_kf(self) -> np.ndarray:
        return invert_se3(self.T_kf_cur)

    def summary(self) -> dict:
        """Scalars only (JSON-able), for logs."""
        return {
            "method": self.method,
            "success": bool(self.success),
            "reason": self.reason,
            "inlier_ratio": float(self.inlier_ratio),
            "valid_ratio": float(self.valid_ratio),
            "photometric_rms": float(self.photometric_rms),
            "geometric_rms": float(self.geometric_rms),
            "iterations": int(self.iterations),
            "num_points": int(self.num_points),
            "time_ms": float(self.time_ms),
        }


def failed_result(T_kf_cur_init: np.ndarray, reason: str, method: str, **fields) -> AlignResult:
    """A failure: the initial guess (never NaN: a non-finite guess becomes identity) and zero information."""
    T = np.asarray(T_kf_cur_init, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        T = np.eye(4)
    return AlignResult(T.copy(), np.zeros((6, 6)), False, reason, method=method, **fields)


# --- SE(3) helpers (numpy, float64) --------------------------------------------------------------


def skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def invert_se3(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def rotation_from_rotvec(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula (float64), Taylor-expanded near zero."""
    theta2 = float(w @ w)
    S = skew(w)
    if theta2 < 1e-12:
        return np.eye(3) + S + 0.5 * S @ S
    theta = np.sqrt(theta2)
    return np.eye(3) + (np.sin(theta) / theta) * S + ((1 - np.cos(theta)) / theta2) * (S @ S)


def se3_retract(v: np.ndarray, w: np.ndarray) -> np.ndarray:
    """[[R(w), v], [0, 1]]: a retraction whose first-order action on a point X is X + v + w x X."""
    T = np.eye(4)
    T[:3, :3] = rotation_from_rotvec(np.asarray(w, dtype=np.float64))
    T[:3, 3] = v
    return T


def adjoint_gtsam(T: np.ndarray) -> np.ndarray:
    """GTSAM's Pose3 AdjointMap, tangent order (w, v): [[R, 0], [[t]x R, R]]."""
    R, t = T[:3, :3], T[:3, 3]
    A = np.zeros((6, 6))
    A[:3, :3] = R
    A[3:, 3:] = R
    A[3:, :3] = skew(t) @ R
    return A


# Permutation between (v, w) and (w, v) orderings (its own inverse).
_SWAP = np.block([[np.zeros((3, 3)), np.eye(3)], [np.eye(3), np.zeros((3, 3))]])


def information_left_to_gtsam(
    information_left: np.ndarray, T_meas: np.ndarray, order: Literal["vw", "wv"]
) -> np.ndarray:
    """Information of a left perturbation T = exp(eps)·T_meas -> GTSAM's right perturbation (w, v).

    ``order`` is the tangent order of ``information_left``: "vw" (translation first, the direct
    aligner) or "wv" (rotation first, Open3D). The sign of eps does not matter for a quadratic form.
    """
    L = np.asarray(information_left, dtype=np.float64)
    if order == "vw":
        L = _SWAP @ L @ _SWAP
    elif order != "wv":
        raise ValueError(f"order must be 'vw' or 'wv', got {order!r}")
    A = adjoint_gtsam(np.asarray(T_meas, dtype=np.float64))
    out = A.T @ L @ A
    return 0.5 * (out + out.T)


def pose_error(T_est: np.ndarray, T_ref: np.ndarray) -> tuple[float, float]:
    """(translation error in the units of T, rotation error in degrees) of T_ref^-1 T_est."""
    E = invert_se3(T_ref) @ T_est
    cos = np.clip((np.trace(E[:3, :3]) - 1) / 2, -1.0, 1.0)
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(np.arccos(cos)))
