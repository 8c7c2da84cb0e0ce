"""Compiled (numba) inner loop of the direct aligner: ``solve_level_kernel`` is one pyramid level's
whole Levenberg-Marquardt loop of ``vo.align.direct.solve_level``.

The same maths as the numpy code in ``vo.align.direct`` (which stays as the reference and as
``AlignConfig.backend = "numpy"``). The numpy version spends its time in ~40 array operations of a
few thousand elements per iteration, each paying numpy's per-call overhead and a trip through
memory, plus the Python of the loop; here one pass over the points does each point's projection,
bilinear gather, residuals and Jacobian rows (stored column-major, (8, 2N)), then the robust weights
and the 8x8 normal equations as 44 contiguous dot products, and the loop (robust scales by
quickselect, the damped 8x8 solve, the SE(3) retraction, accept / reject) stays compiled.
tests/vo/test_align_kernels.py checks every output against the numpy version.

Per-point arithmetic is float64 (float32 in and out), the normal equations' sums float32 as numpy's
matrix product: the numpy version projects in float32, so the two agree to float32 rounding (a few
1e-5 px), not bit for bit.

Importing this module imports numba (~0.3 s); ``vo.align.direct`` imports it at the first alignment.
Kernels are compiled on first use (~25 s on 2 cores) and cached on disk next to this file
(``cache=True``; numba falls back to a user-wide cache folder when this one is read-only).
"""

from __future__ import annotations

import math
from pathlib import Path

import numba
import numpy as np

LOSS_CODES = {"cauchy": 0, "huber": 1, "tukey": 2}


def cache_dir() -> str:
    """Where numba keeps the compiled kernels (next to this file, or its user-wide fallback)."""
    try:
        return str(solve_level_kernel._cache.cache_path)
    except AttributeError:  # numba internals moved: informative only
        return "numba's cache"


def is_compiled() -> bool:
    """Is the level solver in numba's on-disk cache (False: its first call compiles, ~25 s)?"""
    try:
        return Path(solve_level_kernel._cache._cache_file._index_path).is_file()
    except AttributeError:
        return True  # unknown: say nothing


@numba.njit(cache=True, nogil=True)
def residuals_kernel(
    points,  # (N, 3) float32 keyframe points
    intensity,  # (N,) float32
    J_photo_ref,  # (N, 8) float32 at a = 1
    photo_ok,  # (N,) bool
    stack,  # (H, W, C) float32: intensity[, depth, dD/du, dD/dv]
    KR,  # (3, 3) float64: K @ R
    Kt,  # (3,) float64: K @ t
    R,  # (3, 3) float64
    fx, fy, cx, cy,
    a, b,  # brightness
    min_z,  # points with z <= min_z are behind
    exclude,  # (He, We) bool, or (0, 0) for none
    use_photo, use_geo, with_jacobians,
    valid, m, r, JT,  # outputs: (N,) bool, (2N,) bool, (2N,) float32, (8, 2N) float32 (unused without Jacobians)
):
    n = points.shape[0]
    h, w, ch = stack.shape
    he, we = exclude.shape
    has_exclude = he > 0
    for i in range(n):
        X0 = np.float64(points[i, 0])
        X1 = np.float64(points[i, 1])
        X2 = np.float64(points[i, 2])
        q0 = KR[0, 0] * X0 + KR[0, 1] * X1 + KR[0, 2] * X2 + Kt[0]
        q1 = KR[1, 0] * X0 + KR[1, 1] * X1 + KR[1, 2] * X2 + Kt[1]
        z = KR[2, 0] * X0 + KR[2, 1] * X1 + KR[2, 2] * X2 + Kt[2]
        front = z > min_z
        zs = z if front else 1.0
        iz = 1.0 / zs
        u = q0 * iz
        v = q1 * iz
        inside = (u >= 0.0) and (u <= w - 1) and (v >= 0.0) and (v <= h - 1)  # False for NaN
        ok = inside and front
        if ok and has_exclude:
            ui = min(max(int(round(u)), 0), we - 1)
            vi = min(max(int(round(v)), 0), he - 1)
            if exclude[vi, ui]:
                ok = False
        valid[i] = ok
        # bilinear read of all channels (outside points read pixel (0, 0), as the numpy version)
        uu = u if inside else 0.0
        vv = v if inside else 0.0
        u0 = min(math.floor(uu), w - 2.0)
        v0 = min(math.floor(vv), h - 2.0)
        fu = uu - u0
        fv = vv - v0
        iu = int(u0)
        iv = int(v0)
        w00 = (1.0 - fu) * (1.0 - fv)
        w01 = fu * (1.0 - fv)
        w10 = (1.0 - fu) * fv
        w11 = fu * fv
        I = (w00 * stack[iv, iu, 0] + w01 * stack[iv, iu + 1, 0]
             + w10 * stack[iv + 1, iu, 0] + w11 * stack[iv + 1, iu + 1, 0])
        # photometric row i
        mp = use_photo and ok and photo_ok[i]
        m[i] = mp
        r[i] = (I - (a * intensity[i] + b)) if mp else 0.0
        if with_jacobians:
            if use_photo:
                for k in range(6):
                    JT[k, i] = J_photo_ref[i, k] * a  # inverse-compositional pose columns scale with a
                JT[6, i] = J_photo_ref[i, 6]
                JT[7, i] = J_photo_ref[i, 7]
            else:
                for k in range(8):
                    JT[k, i] = 0.0
        # geometric row n + i
        j = n + i
        if use_geo:
            d00 = stack[iv, iu, 1]
            d01 = stack[iv, iu + 1, 1]
            d10 = stack[iv + 1, iu, 1]
            d11 = stack[iv + 1, iu + 1, 1]
            mg = ok and min(min(d00, d01), min(d10, d11)) > 0
            dc = w00 * d00 + w01 * d01 + w10 * d10 + w11 * d11
            ssum = dc + zs
            m[j] = mg
            r[j] = ((dc - zs) / ssum) if mg else 0.0
            if with_jacobians:
                gu = (w00 * stack[iv, iu, 2] + w01 * stack[iv, iu + 1, 2]
                      + w10 * stack[iv + 1, iu, 2] + w11 * stack[iv + 1, iu + 1, 2])
                gv = (w00 * stack[iv, iu, 3] + w01 * stack[iv, iu + 1, 3]
                      + w10 * stack[iv + 1, iu, 3] + w11 * stack[iv + 1, iu + 1, 3])
                inv = 2.0 / (ssum * ssum)
                kz = zs * inv * iz
                e0 = gu * fx * kz
                e1 = gv * fy * kz
                e2 = -(gu * (u - cx) + gv * (v - cy)) * kz - dc * inv
                # chain through Y = R (X + v + w x X) + t: c = dr/dY R, then [c, X x c]
                c0 = e0 * R[0, 0] + e1 * R[1, 0] + e2 * R[2, 0]
                c1 = e0 * R[0, 1] + e1 * R[1, 1] + e2 * R[2, 1]
                c2 = e0 * R[0, 2] + e1 * R[1, 2] + e2 * R[2, 2]
                JT[0, j] = c0
                JT[1, j] = c1
                JT[2, j] = c2
                JT[3, j] = X1 * c2 - X2 * c1
                JT[4, j] = X2 * c0 - X0 * c2
                JT[5, j] = X0 * c1 - X1 * c0
                JT[6, j] = 0.0
                JT[7, j] = 0.0
        else:
            m[j] = False
            r[j] = 0.0
            if with_jacobians:
                for k in range(8):
                    JT[k, j] = 0.0


@numba.njit(cache=True, nogil=True)
def _rho_weight(x, loss, c):
    """(rho(x), IRLS weight) of the robust loss (codes in LOSS_CODES; ``c`` its constant)."""
    if loss == 0:  # Cauchy
        s = x * x / (c * c)
        return 0.5 * c * c * math.log1p(s), 1.0 / (1.0 + s)
    if loss == 1:  # Huber
        ax = abs(x)
        if ax <= c:
            return 0.5 * x * x, 1.0
        return c * (ax - 0.5 * c), c / max(ax, 1e-12)
    t = 1.0 - x * x / (c * c)  # Tukey
    if t < 0.0:
        t = 0.0
    return (c * c / 6.0) * (1.0 - t * t * t), t * t


@numba.njit(cache=True, nogil=True)
def robust_cost_kernel(m, r, n, inv_photo, inv_geo, tw_photo, tw_geo, loss, c):
    """sum over rows of term weight x rho(r / scale); rows 0..n-1 photometric, n..2n-1 geometric."""
    total = 0.0
    for j in range(2 * n):
        if m[j]:
            if j < n:
                rho, _ = _rho_weight(r[j] * inv_photo, loss, c)
                total += tw_photo * rho
            else:
                rho, _ = _rho_weight(r[j] * inv_geo, loss, c)
                total += tw_geo * rho
    return total


@numba.njit(cache=True, nogil=True, fastmath=True)
def _weighted_products(w, JT, r, H, g):
    """H = sum_j w_j J_j J_j^T, g = sum_j w_j J_j r_j over the columns of JT (8, M): 36 + 8 dot
    products over contiguous rows (vectorised: fastmath lets the sums reorder), float64 out."""
    nrow = r.shape[0]
    for p in range(8):
        acc = np.float32(0.0)
        for j in range(nrow):
            acc += w[j] * JT[p, j] * r[j]
        g[p] = acc
        for q in range(p, 8):
            acc = np.float32(0.0)
            for j in range(nrow):
                acc += w[j] * JT[p, j] * JT[q, j]
            H[p, q] = acc
            H[q, p] = acc


@numba.njit(cache=True, nogil=True)
def robust_system_kernel(m, r, JT, n, inv_photo, inv_geo, tw_photo, tw_geo, loss, c, H, g, w):
    """The robust cost (as ``robust_cost_kernel``) and the IRLS-weighted normal equations
    H = sum w J^T J, g = sum w J^T r (w = IRLS weight x term weight / scale^2; ``w`` (2N,) float32 is
    scratch), written into H (8, 8) and g (8,)."""
    total = 0.0
    for j in range(2 * n):
        if not m[j]:
            w[j] = 0.0
            continue
        if j < n:
            rho, wr = _rho_weight(r[j] * inv_photo, loss, c)
            total += tw_photo * rho
            w[j] = wr * tw_photo * inv_photo * inv_photo
        else:
            rho, wr = _rho_weight(r[j] * inv_geo, loss, c)
            total += tw_geo * rho
            w[j] = wr * tw_geo * inv_geo * inv_geo
    _weighted_products(w, JT, r, H, g)
    return total


@numba.njit(cache=True, nogil=True)
def robust_scale_kernel(m, r, lo, hi, floor, buf):
    """max(1.4826 * median |r[lo:hi]| over the rows in m, floor) (the upper median, as the numpy
    version: one partition at len // 2); ``buf`` is scratch of at least hi - lo."""
    k = 0
    for j in range(lo, hi):
        if m[j]:
            buf[k] = abs(r[j])
            k += 1
    if k == 0:
        return floor
    return max(1.4826 * _kth_smallest(buf, k, k // 2), floor)


@numba.njit(cache=True, nogil=True)
def _kth_smallest(a, n, kth):
    """The kth smallest (0-based) of a[:n], reordering a[:n] (quickselect; np.partition's value, and
    a compile 20x quicker than numba's np.partition)."""
    lo, hi = 0, n - 1
    while lo < hi:
        mid = (lo + hi) // 2  # median of three as the pivot
        x, y, z = a[lo], a[mid], a[hi]
        pivot = max(min(x, y), min(max(x, y), z))
        i, j = lo, hi
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                tmp = a[i]
                a[i] = a[j]
                a[j] = tmp
                i += 1
                j -= 1
        if kth <= j:
            hi = j
        elif kth >= i:
            lo = i
        else:
            break
    return a[kth]


@numba.njit(cache=True, nogil=True)
def _count_rows(m, lo, hi):
    k = 0
    for j in range(lo, hi):
        if m[j]:
            k += 1
    return k


@numba.njit(cache=True, nogil=True)
def _solve8(A, b, x):
    """x = A^-1 b for an 8x8 system by Gaussian elimination with partial pivoting (LAPACK gesv's
    method); False when a pivot is exactly zero (singular)."""
    M = A.copy()
    y = b.copy()
    for col in range(8):
        piv = col
        best = abs(M[col, col])
        for rr in range(col + 1, 8):
            if abs(M[rr, col]) > best:
                best = abs(M[rr, col])
                piv = rr
        if best == 0.0:
            return False
        if piv != col:
            for k in range(8):
                tmp = M[col, k]
                M[col, k] = M[piv, k]
                M[piv, k] = tmp
            tmp = y[col]
            y[col] = y[piv]
            y[piv] = tmp
        for rr in range(col + 1, 8):
            f = M[rr, col] / M[col, col]
            if f != 0.0:
                for k in range(col, 8):
                    M[rr, k] -= f * M[col, k]
                y[rr] -= f * y[col]
    for col in range(7, -1, -1):
        acc = y[col]
        for k in range(col + 1, 8):
            acc -= M[col, k] * x[k]
        x[col] = acc / M[col, col]
    return True


@numba.njit(cache=True, nogil=True)
def _retract_right(T, step, out):
    """out = T @ [[R(w), v], [0, 1]] with (v, w) = step[:3], step[3:6] (Rodrigues, Taylor-expanded
    near zero: ``vo.align.result.se3_retract``)."""
    w0, w1, w2 = step[3], step[4], step[5]
    theta2 = w0 * w0 + w1 * w1 + w2 * w2
    if theta2 < 1e-12:
        A, B = 1.0, 0.5
    else:
        theta = math.sqrt(theta2)
        A, B = math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta2
    # R = I + A S + B S^2 with S = [w]x; S^2 = w w^T - theta2 I
    D = np.empty((4, 4))
    D[0, 0] = 1.0 + B * (w0 * w0 - theta2)
    D[1, 1] = 1.0 + B * (w1 * w1 - theta2)
    D[2, 2] = 1.0 + B * (w2 * w2 - theta2)
    D[0, 1] = -A * w2 + B * w0 * w1
    D[1, 0] = A * w2 + B * w0 * w1
    D[0, 2] = A * w1 + B * w0 * w2
    D[2, 0] = -A * w1 + B * w0 * w2
    D[1, 2] = -A * w0 + B * w1 * w2
    D[2, 1] = A * w0 + B * w1 * w2
    for i in range(3):
        D[i, 3] = step[i]
        D[3, i] = 0.0
    D[3, 3] = 1.0
    for i in range(4):
        for k in range(4):
            acc = 0.0
            for j in range(4):
                acc += T[i, j] * D[j, k]
            out[i, k] = acc


@numba.njit(cache=True, nogil=True)
def _prior_cost(m, n, inv_photo, ab, affine, prior):
    if not affine:
        return 0.0
    n_photo = _count_rows(m, 0, n)
    if n_photo == 0:
        return 0.0
    lam = prior * n_photo * inv_photo * inv_photo
    return 0.5 * lam * ((ab[0] - 1.0) ** 2 + ab[1] * ab[1])


@numba.njit(cache=True, nogil=True)
def _add_prior(H, g, m, n, inv_photo, ab, affine, prior):
    """``vo.align.direct._add_brightness_prior``: the prior on (a, b), or (a, b) held fixed."""
    n_photo = _count_rows(m, 0, n)
    if n_photo > 0 and affine:
        lam = prior * n_photo * inv_photo * inv_photo
        H[6, 6] += lam
        H[7, 7] += lam
        g[6] += lam * (ab[0] - 1.0)
        g[7] += lam * ab[1]
    else:
        for k in range(8):
            H[6, k] = 0.0
            H[7, k] = 0.0
            H[k, 6] = 0.0
            H[k, 7] = 0.0
        g[6] = 0.0
        g[7] = 0.0
        H[6, 6] = 1.0
        H[7, 7] = 1.0


@numba.njit(cache=True, nogil=True)
def _evaluate(points, intensity, J_photo_ref, photo_ok, stack, K, T, ab, min_z, exclude, use_photo, use_geo,
              valid, m, r, JT):  # fmt: skip
    R = np.empty((3, 3))
    KR = np.zeros((3, 3))
    Kt = np.zeros(3)
    for i in range(3):
        for k in range(3):
            R[i, k] = T[i, k]
    for i in range(3):
        for k in range(3):
            for j in range(3):
                KR[i, k] += K[i, j] * R[j, k]
            Kt[i] += K[i, k] * T[k, 3]
    residuals_kernel(points, intensity, J_photo_ref, photo_ok, stack, KR, Kt, R, K[0, 0], K[1, 1], K[0, 2],
                     K[1, 2], ab[0], ab[1], min_z, exclude, use_photo, use_geo, True, valid, m, r, JT)  # fmt: skip


# LevelSolve statuses, as codes
CONVERGED, MAX_ITERATIONS, TOO_FEW_PIXELS, NO_DESCENT, NOT_FINITE = 0, 1, 2, 3, 4
STATUS_NAMES = ("converged", "max_iterations", "too_few_pixels", "no_descent", "not_finite")


@numba.njit(cache=True, nogil=True)
def solve_level_kernel(
    points, intensity, J_photo_ref, photo_ok, stack, K, T_init, ab_init,
    min_z, exclude, use_photo, use_geo,
    affine, prior, floor_photo, floor_geo, tw_photo, tw_geo, loss, c,
    lam_init, lam_max, lam_min, lam_dec, lam_inc,
    iterations, min_level_points, tol_t, tol_r,
    valid, m, r, JT, T_out, ab_out, scales_out,
):  # fmt: skip
    """``vo.align.direct.solve_level`` (Levenberg-Marquardt on one level), compiled whole.

    ``valid``, ``m``, ``r``, ``JT`` are (2, ...) double buffers (the accepted state and a trial);
    returns (status code, iterations, index of the buffer holding the final residuals); the final
    T_cur_kf, (a, b) and robust scales go to ``T_out``, ``ab_out``, ``scales_out``.
    """
    n = points.shape[0]
    T = T_init.copy()
    ab = ab_init.copy()
    cur = 0
    buf = np.empty(n, np.float64)
    w = np.empty(2 * n, np.float32)
    H = np.empty((8, 8))
    g = np.empty(8)
    Hd = np.empty((8, 8))
    step = np.empty(8)
    neg_g = np.empty(8)
    T_new = np.empty((4, 4))
    ab_new = np.empty(2)

    _evaluate(points, intensity, J_photo_ref, photo_ok, stack, K, T, ab, min_z, exclude, use_photo, use_geo,
              valid[cur], m[cur], r[cur], JT[cur])
    T_out[:, :] = T
    ab_out[:] = ab
    if _count_rows(m[cur], 0, 2 * n) < min_level_points:
        return TOO_FEW_PIXELS, 0, cur
    s_photo = robust_scale_kernel(m[cur], r[cur], 0, n, floor_photo, buf)
    s_geo = robust_scale_kernel(m[cur], r[cur], n, 2 * n, floor_geo, buf)
    cost = robust_system_kernel(m[cur], r[cur], JT[cur], n, 1.0 / s_photo, 1.0 / s_geo, tw_photo, tw_geo, loss, c, H, g, w)
    cost += _prior_cost(m[cur], n, 1.0 / s_photo, ab, affine, prior)
    _add_prior(H, g, m[cur], n, 1.0 / s_photo, ab, affine, prior)
    lam = lam_init
    done = 0
    status = MAX_ITERATIONS
    for _ in range(iterations):
        done += 1
        for i in range(8):
            for k in range(8):
                Hd[i, k] = H[i, k]
            Hd[i, i] += lam * H[i, i] + 1e-12
            neg_g[i] = -g[i]
        if not _solve8(Hd, neg_g, step):
            status = NOT_FINITE
            break
        finite = True
        for i in range(8):
            if not math.isfinite(step[i]):
                finite = False
        if not finite:
            status = NOT_FINITE
            break
        small = (math.sqrt(step[0] ** 2 + step[1] ** 2 + step[2] ** 2) < tol_t
                 and math.sqrt(step[3] ** 2 + step[4] ** 2 + step[5] ** 2) < tol_r)
        _retract_right(T, step, T_new)
        ab_new[0] = ab[0] + step[6] if affine else ab[0]
        ab_new[1] = ab[1] + step[7] if affine else ab[1]
        trial = 1 - cur
        _evaluate(points, intensity, J_photo_ref, photo_ok, stack, K, T_new, ab_new, min_z, exclude, use_photo, use_geo,
                  valid[trial], m[trial], r[trial], JT[trial])
        if _count_rows(m[trial], 0, 2 * n) >= min_level_points:
            cost_new = robust_cost_kernel(m[trial], r[trial], n, 1.0 / s_photo, 1.0 / s_geo, tw_photo, tw_geo, loss, c)
            cost_new += _prior_cost(m[trial], n, 1.0 / s_photo, ab_new, affine, prior)
        else:
            cost_new = np.inf
        if cost_new <= cost:
            T[:, :] = T_new
            ab[:] = ab_new
            cur = trial
            s_photo = robust_scale_kernel(m[cur], r[cur], 0, n, floor_photo, buf)
            s_geo = robust_scale_kernel(m[cur], r[cur], n, 2 * n, floor_geo, buf)
            cost = robust_system_kernel(m[cur], r[cur], JT[cur], n, 1.0 / s_photo, 1.0 / s_geo, tw_photo, tw_geo, loss, c, H, g, w)
            cost += _prior_cost(m[cur], n, 1.0 / s_photo, ab, affine, prior)
            _add_prior(H, g, m[cur], n, 1.0 / s_photo, ab, affine, prior)
            lam = max(lam * lam_dec, lam_min)
            if small:
                status = CONVERGED
                break
        elif small:
            status = CONVERGED  # a negligible step that does not lower the cost (rounding): at the minimum
            break
        else:
            lam *= lam_inc
            if lam > lam_max:
                status = NO_DESCENT
                break
    T_out[:, :] = T
    ab_out[:] = ab
    scales_out[0] = s_photo
    scales_out[1] = s_geo
    return status, done, cur
