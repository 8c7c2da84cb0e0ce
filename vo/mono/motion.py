"""Frame motion from correspondences: essential matrix (R, t direction) and PnP on keyframe depth.

Both return ``T_cur_kf`` (maps keyframe points into the current camera, ``p_cur = T_cur_kf p_kf``).

- ``essential_motion``: 5-point RANSAC (``cv2.findEssentialMat``) and the cheirality check
  (``cv2.decomposeEssentialMat``, the candidate with most inliers in front of both cameras) on
  *normalised* coordinates K^-1 [u, v, 1] (so fx != fy and any principal point are exact; the pixel threshold is divided by the mean focal length); ``t`` has unit length.
  Its ``parallax_px`` is the rotation-compensated median parallax of the inliers,
  |p_cur - pi(K R K^-1 p_kf)|, which is ~0 for a pure rotation however large the flow.
  RANSAC (OpenCV's USAC) returns its best minimal-sample model; it is then refined by Gauss-Newton
  (Huber weights) on the Sampson error of its inliers (R on SO(3), t on the unit sphere): on 2000
  matches with 0.3 px noise and 30 % outliers the direction error went from 0.61 to 0.39 deg
  (plain RANSAC: 3.3 deg).
- ``pnp_motion``: ``cv2.solvePnPRansac`` (EPnP inside RANSAC) on the keyframe points back-projected
  with their depth, refined by ``cv2.solvePnPRefineLM`` on the inliers; the translation is in
  keyframe depth units.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vo.mono.config import MotionConfig


@dataclass
class MotionEstimate:
    T_cur_kf: np.ndarray  # (4, 4); translation has unit length for the essential matrix
    inliers: np.ndarray  # (N,) bool over the matches given
    inlier_ratio: float
    parallax_px: float = 0.0  # rotation-compensated median parallax of the inliers (essential only)
    method: str = ""  # "essential" | "pnp"

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())


def normalise(pts: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) -> normalised image coordinates (N, 2)."""
    K = np.asarray(K, np.float64)
    return np.stack([(pts[:, 0] - K[0, 2]) / K[0, 0], (pts[:, 1] - K[1, 2]) / K[1, 1]], 1)


def project(X: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 3) camera points -> (N, 2) pixels."""
    z = X[:, 2]
    return np.stack([K[0, 0] * X[:, 0] / z + K[0, 2], K[1, 1] * X[:, 1] / z + K[1, 2]], 1)


def backproject(pts: np.ndarray, depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    n = normalise(pts, K)
    return np.stack([n[:, 0] * depth, n[:, 1] * depth, depth], 1)


def to_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.ravel(t)
    return T


def rotation_compensated_parallax(pts_kf: np.ndarray, pts_cur: np.ndarray, R: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Per match |p_cur - pi(K R K^-1 p_kf)| (pixels): the flow a rotation alone cannot explain."""
    n = normalise(pts_kf, K)
    rays = np.concatenate([n, np.ones((len(n), 1))], 1) @ np.asarray(R).T
    with np.errstate(divide="ignore", invalid="ignore"):
        p = project(rays, np.asarray(K, np.float64))
    d = np.linalg.norm(pts_cur - p, axis=1)
    return np.where(np.isfinite(d), d, np.inf)


def essential_motion(pts_kf: np.ndarray, pts_cur: np.ndarray, K: np.ndarray, cfg: MotionConfig) -> MotionEstimate | None:
    """R and the unit translation direction of T_cur_kf (None when RANSAC finds no model)."""
    n = len(pts_kf)
    if n < max(cfg.min_inliers, 5):
        return None
    K = np.asarray(K, np.float64)
    a, b = normalise(pts_kf, K), normalise(pts_cur, K)
    f = 0.5 * (K[0, 0] + K[1, 1])
    thr = cfg.ransac_threshold_px / f
    E, mask = cv2.findEssentialMat(a, b, focal=1.0, pp=(0.0, 0.0), method=cv2.USAC_DEFAULT, prob=cfg.ransac_confidence, threshold=thr)
    if E is None or E.shape[0] < 3 or mask is None:
        return None
    ransac_in = mask.ravel() > 0
    # the four (R, t) of each E: the one with most RANSAC inliers in front of both cameras
    best = None
    for k in range(E.shape[0] // 3):
        R1, R2, tk = cv2.decomposeEssentialMat(E[3 * k : 3 * k + 3])
        for Rc, tc in ((R1, tk), (R1, -tk), (R2, tk), (R2, -tk)):
            front = ransac_in & _in_front(a, b, Rc, np.ravel(tc))
            if best is None or front.sum() > best[0].sum():
                best = (front, Rc, np.ravel(tc))
    inl, R, t = best
    if inl.sum() < cfg.min_inliers or not np.all(np.isfinite(R)) or not np.all(np.isfinite(t)):
        return None
    t = np.ravel(t) / max(np.linalg.norm(t), 1e-12)
    R, t = refine_essential(a[inl], b[inl], R, t, thr)
    # inliers at the refined model, in front of both cameras
    inl = (np.abs(sampson(a, b, R, t)) < thr) & _in_front(a, b, R, t)
    if inl.sum() < cfg.min_inliers:
        return None
    par = rotation_compensated_parallax(pts_kf[inl], pts_cur[inl], R, K)
    return MotionEstimate(to_T(R, t), inl, float(inl.sum()) / n, float(np.median(par)), "essential")


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def sampson(a: np.ndarray, b: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Signed Sampson distance (normalised units) of matches a -> b under E = [t]x R."""
    E = _skew(t) @ R
    au, av, bu, bv = a[:, 0], a[:, 1], b[:, 0], b[:, 1]
    # element-wise (no BLAS threads for (N, 3) x (3, 3) products)
    Ea0 = E[0, 0] * au + E[0, 1] * av + E[0, 2]
    Ea1 = E[1, 0] * au + E[1, 1] * av + E[1, 2]
    Ea2 = E[2, 0] * au + E[2, 1] * av + E[2, 2]
    Etb0 = E[0, 0] * bu + E[1, 0] * bv + E[2, 0]
    Etb1 = E[0, 1] * bu + E[1, 1] * bv + E[2, 1]
    num = bu * Ea0 + bv * Ea1 + Ea2
    den = np.sqrt(Ea0**2 + Ea1**2 + Etb0**2 + Etb1**2) + 1e-15
    return num / den


def _in_front(a, b, R, t) -> np.ndarray:
    """Cheirality of the midpoint triangulation: positive depth in both views."""
    au, av, bu, bv = a[:, 0], a[:, 1], b[:, 0], b[:, 1]
    ra = [R[i, 0] * au + R[i, 1] * av + R[i, 2] for i in range(3)]  # keyframe ray in the current frame
    bh = [bu, bv, np.ones_like(bu)]
    # solve z_a * ra + t = z_b * bh in least squares per match
    A11 = ra[0] ** 2 + ra[1] ** 2 + ra[2] ** 2
    A12 = -(ra[0] * bu + ra[1] * bv + ra[2])
    A22 = bu**2 + bv**2 + 1.0
    r1 = -(ra[0] * t[0] + ra[1] * t[1] + ra[2] * t[2])
    r2 = bh[0] * t[0] + bh[1] * t[1] + t[2]
    det = A11 * A22 - A12 * A12
    with np.errstate(divide="ignore", invalid="ignore"):
        za = (A22 * r1 - A12 * r2) / det
        zb = (A11 * r2 - A12 * r1) / det
    return (za > 0) & (zb > 0)


def refine_essential(
    a: np.ndarray, b: np.ndarray, R: np.ndarray, t: np.ndarray, scale: float, iterations: int = 6
) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton (Huber weights at ``scale``, numeric Jacobian) on the Sampson error over R
    (3 dof, left increment) and the unit t (2 dof on its tangent plane)."""
    R = np.asarray(R, np.float64)
    t = np.asarray(t, np.float64) / np.linalg.norm(t)
    h = 1e-6
    for _ in range(iterations):
        e1 = np.cross(t, [1.0, 0.0, 0.0] if abs(t[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(t, e1)

        def unpack(x):
            tx = t + x[3] * e1 + x[4] * e2
            return _rotvec_matrix(x[:3]) @ R, tx / np.linalg.norm(tx)

        r0 = sampson(a, b, R, t)
        J = np.empty((len(r0), 5))
        for k in range(5):
            x = np.zeros(5)
            x[k] = h
            J[:, k] = (sampson(a, b, *unpack(x)) - r0) / h
        w = np.minimum(1.0, scale / np.maximum(np.abs(r0), 1e-15))  # Huber
        Jw = J * w[:, None]
        H = Jw.T @ J + 1e-9 * np.eye(5)
        dx = -np.linalg.solve(H, Jw.T @ r0)
        if not np.all(np.isfinite(dx)):
            break
        R_new, t_new = unpack(dx)
        w_new = np.minimum(1.0, scale / np.maximum(np.abs(sampson(a, b, R_new, t_new)), 1e-15))
        cost = lambda r, ww: float(np.sum(ww * r * r))  # noqa: E731
        if cost(sampson(a, b, R_new, t_new), w) > cost(r0, w):
            break
        R, t = R_new, t_new
        if np.linalg.norm(dx) < 1e-9:
            break
    return R, t


def _rotvec_matrix(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    S = _skew(w)
    if th < 1e-12:
        return np.eye(3) + S
    return np.eye(3) + np.sin(th) / th * S + (1 - np.cos(th)) / th**2 * (S @ S)


def pnp_motion(
    pts_kf: np.ndarray,
    depth_kf: np.ndarray,
    pts_cur: np.ndarray,
    K: np.ndarray,
    cfg: MotionConfig,
    T_guess: np.ndarray | None = None,
) -> MotionEstimate | None:
    """T_cur_kf from keyframe 3-D points (depth units) and their current pixels (None on failure)."""
    ok = np.isfinite(depth_kf) & (depth_kf > 0)
    if ok.sum() < max(cfg.min_inliers, 6):
        return None
    K = np.asarray(K, np.float64)
    X = backproject(pts_kf, depth_kf, K)
    obj = np.ascontiguousarray(X[ok], np.float64)
    img = np.ascontiguousarray(pts_cur[ok], np.float64)
    kw = {}
    if T_guess is not None:
        rvec0, _ = cv2.Rodrigues(np.asarray(T_guess, np.float64)[:3, :3])
        kw = {"rvec": rvec0, "tvec": np.asarray(T_guess, np.float64)[:3, 3:].copy(), "useExtrinsicGuess": True}
    found, rvec, tvec, idx = cv2.solvePnPRansac(
        obj,
        img,
        K,
        None,
        iterationsCount=cfg.pnp_iterations,
        reprojectionError=cfg.pnp_threshold_px,
        confidence=cfg.ransac_confidence,
        flags=cv2.SOLVEPNP_ITERATIVE if T_guess is not None else cv2.SOLVEPNP_EPNP,
        **kw,
    )
    if not found or idx is None or len(idx) < cfg.min_inliers:
        return None
    idx = idx.ravel()
    rvec, tvec = cv2.solvePnPRefineLM(obj[idx], img[idx], K, None, rvec, tvec)
    R, _ = cv2.Rodrigues(rvec)
    T = to_T(R, tvec)
    if not np.all(np.isfinite(T)):
        return None
    # inliers at the refined pose
    Y = obj @ R.T + T[:3, 3]
    front = Y[:, 2] > 1e-9
    err = np.full(len(obj), np.inf)
    err[front] = np.linalg.norm(project(Y[front], K) - img[front], axis=1)
    inl_ok = err < cfg.pnp_threshold_px
    inliers = np.zeros(len(pts_kf), bool)
    inliers[np.flatnonzero(ok)[inl_ok]] = True
    if inliers.sum() < cfg.min_inliers:
        return None
    return MotionEstimate(T, inliers, float(inliers.sum()) / len(pts_kf), 0.0, "pnp")


def translation_given_rotation(
    pts_kf: np.ndarray, depth_kf: np.ndarray, pts_cur: np.ndarray, R: np.ndarray, K: np.ndarray, cfg: MotionConfig, iterations: int = 5
) -> MotionEstimate | None:
    """T_cur_kf = [R | t] with R given (from the essential matrix) and t from the keyframe depth:
    linear least squares on the reprojection constraints x_n (R X + t)_z = (R X + t)_x (and y),
    reweighted (Huber at the PnP threshold) and divided by the point's depth in the current frame.
    With little parallax E's rotation is still good while its direction is not, and full PnP on
    network depth trades rotation for depth error; this keeps E's rotation."""
    ok = np.isfinite(depth_kf) & (depth_kf > 0)
    if ok.sum() < max(cfg.min_inliers, 6):
        return None
    K = np.asarray(K, np.float64)
    X = backproject(pts_kf[ok], depth_kf[ok], K)
    RX = X @ np.asarray(R, np.float64).T
    n = normalise(pts_cur[ok], K)
    u, v = n[:, 0], n[:, 1]
    zeros, ones = np.zeros_like(u), np.ones_like(u)
    A = np.concatenate([np.stack([ones, zeros, -u], 1), np.stack([zeros, ones, -v], 1)])
    b = np.concatenate([u * RX[:, 2] - RX[:, 0], v * RX[:, 2] - RX[:, 1]])
    f = 0.5 * (K[0, 0] + K[1, 1])
    thr = cfg.pnp_threshold_px / f
    t = np.zeros(3)
    w = np.ones(len(u))
    for it in range(iterations + 1):
        if it == iterations:  # the last solve: inliers only, unweighted
            w = (err <= thr).astype(np.float64)
            if w.sum() < 3:
                return None
        z = np.maximum(RX[:, 2] + t[2], 1e-6)
        ww = np.concatenate([w / z, w / z])
        t_new, *_ = np.linalg.lstsq(A * ww[:, None], b * ww, rcond=None)
        if not np.all(np.isfinite(t_new)):
            return None
        t = t_new
        Y = RX + t
        front = Y[:, 2] > 1e-6
        err = np.full(len(u), np.inf)
        err[front] = np.hypot(Y[front, 0] / Y[front, 2] - u[front], Y[front, 1] / Y[front, 2] - v[front])
        w = np.where(err <= thr, 1.0, np.where(np.isfinite(err), thr / np.maximum(err, 1e-15), 0.0))
    inl_ok = err < thr
    inliers = np.zeros(len(pts_kf), bool)
    inliers[np.flatnonzero(ok)[inl_ok]] = True
    if inliers.sum() < cfg.min_inliers:
        return None
    return MotionEstimate(to_T(R, t), inliers, float(inliers.sum()) / len(pts_kf), 0.0, "rotation_pnp")


def rotation_from_bearings(pts_kf: np.ndarray, pts_cur: np.ndarray, K: np.ndarray, iterations: int = 3, threshold_px: float = 2.0) -> np.ndarray:
    """The rotation R (of T_cur_kf) that best maps keyframe bearings onto current ones, ignoring
    translation (Kabsch on unit rays, reweighted: matches more than ``threshold_px`` off get less
    weight). Exact for a pure rotation; with little parallax close to the true rotation whatever
    the depth, which is what full PnP on network depth is checked against."""
    K = np.asarray(K, np.float64)
    a, b = normalise(pts_kf, K), normalise(pts_cur, K)
    A = np.concatenate([a, np.ones((len(a), 1))], 1)
    B = np.concatenate([b, np.ones((len(b), 1))], 1)
    A /= np.linalg.norm(A, axis=1, keepdims=True)
    B /= np.linalg.norm(B, axis=1, keepdims=True)
    w = np.ones(len(A))
    thr = threshold_px / (0.5 * (K[0, 0] + K[1, 1]))
    R = np.eye(3)
    for it in range(iterations + 1):
        if it == iterations:  # last solve: inliers only
            w = (err <= thr).astype(np.float64)
            if w.sum() < 3:
                break
        H = (B * w[:, None]).T @ A
        U, _, Vt = np.linalg.svd(H)
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
        R = U @ D @ Vt
        err = np.linalg.norm(B - A @ R.T, axis=1)
        w = np.minimum(1.0, thr / np.maximum(err, 1e-15))
    return R
