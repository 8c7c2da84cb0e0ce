"""Depth -> RGB registration: exact geometry on a known scene, z-buffering, and real 7-Scenes edges."""

import cv2
import numpy as np
import pytest

from sequences import open_sequence
from sequences.intrinsics import K_from_params
from sequences.registration import DepthRegistration
from se3_helpers import se3 as _T

K_DEPTH = K_from_params(290.0, 281.0, 83.3, 61.7)  # asymmetric on purpose
K_RGB = K_from_params(251.0, 262.0, 79.1, 57.4)
SIZE = (160, 120)


def _plane_depth(K, size, n, d):
    """Depth (z) of the plane n.X = d seen by a camera K: z = d / (n . K^-1 p)."""
    W, H = size
    v, u = np.mgrid[0:H, 0:W]
    rays = np.linalg.solve(K, np.stack([u.ravel(), v.ravel(), np.ones(W * H)]))
    return (d / (n @ rays)).reshape(H, W).astype(np.float32)


def test_plane_is_registered_to_its_analytic_depth():
    T_rgb_depth = _T([0.02, -0.03, 0.01], [0.05, -0.01, 0.02])
    n_d, d_d = np.array([0.1, -0.05, 1.0]), 2.0  # plane in the depth frame
    depth_d = _plane_depth(K_DEPTH, SIZE, n_d, d_d)
    reg = DepthRegistration(K_DEPTH, SIZE, K_RGB, SIZE, T_rgb_depth)
    out = reg(depth_d)
    # the same plane in RGB coordinates: X_d = R^T (X_r - t)  =>  (R n).X_r = d + (R n).t
    R, t = T_rgb_depth[:3, :3], T_rgb_depth[:3, 3]
    n_r = R @ n_d
    expected = _plane_depth(K_RGB, SIZE, n_r, d_d + n_r @ t)
    valid = out > 0
    assert valid.mean() > 0.6  # the RGB camera (wider view) sees the plane over most of its image
    rel = np.abs(out[valid] - expected[valid]) / expected[valid]
    # nearest-pixel splatting: the depth comes from a point at most ~0.7 px from the pixel centre
    assert np.median(rel) < 1e-3 and rel.max() < 5e-3


def test_identity_registration_is_exact():
    depth = np.random.default_rng(0).uniform(0.5, 4.0, (SIZE[1], SIZE[0])).astype(np.float32)
    depth[10:20, 30:50] = 0
    out = DepthRegistration(K_DEPTH, SIZE, K_DEPTH, SIZE, np.eye(4))(depth)
    np.testing.assert_array_equal(out, depth)


def test_nearest_surface_wins():
    # foreground square at 1 m in front of a wall at 3 m; the RGB camera sits 10 cm to the right, so
    # wall points hidden behind the square in the RGB view project onto the same pixels as the square
    depth = np.full((SIZE[1], SIZE[0]), 3.0, np.float32)
    depth[40:80, 60:100] = 1.0
    T = _T([0, 0, 0], [-0.10, 0, 0])  # RGB camera at +10 cm x: points move by -0.1 m in its frame
    out = DepthRegistration(K_DEPTH, SIZE, K_RGB, SIZE, T)(depth)
    # where the square's corners land in the RGB view
    ray = lambda u, v: np.linalg.solve(K_DEPTH, [u, v, 1.0])
    corners = [(ray(u, v) * 1.0 + T[:3, 3]) for u, v in [(60, 40), (99, 79)]]
    (u0, v0), (u1, v1) = [(K_RGB @ c)[:2] / c[2] for c in corners]
    inner = out[int(np.ceil(v0)) + 1 : int(v1) - 1, int(np.ceil(u0)) + 1 : int(u1) - 1]
    assert inner.size > 500
    np.testing.assert_allclose(inner, 1.0, atol=1e-6)  # never the wall behind it
    # and the wall left of the square got holes (disocclusion), not foreground smeared into it
    assert (out == 0).sum() > 0


def test_static_and_general_paths_agree():
    depth = np.random.default_rng(1).uniform(0.5, 4.0, (SIZE[1], SIZE[0])).astype(np.float32)
    T = _T([0.03, 0.01, -0.02], [0, 0, 0])  # rotation only: the depth-independent fast path
    fast = DepthRegistration(K_DEPTH, SIZE, K_RGB, (150, 110), T)
    assert fast._static
    slow = DepthRegistration(K_DEPTH, SIZE, K_RGB, (150, 110), T)
    slow._static = False
    np.testing.assert_allclose(fast(depth), slow(depth), rtol=1e-6)


def test_wrong_shape_is_rejected():
    reg = DepthRegistration(K_DEPTH, SIZE, K_RGB, SIZE)
    with pytest.raises(ValueError, match="160x120"):
        reg(np.ones((10, 10), np.float32))


def _edges(x):
    gx = cv2.Sobel(x, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(x, cv2.CV_32F, 0, 1, ksize=3)
    return np.hypot(gx, gy)


def _edge_correlation(gray, depth):
    """Correlation of (blurred) depth edges with image edges over well-inside valid depth."""
    valid = cv2.erode((depth > 0).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    e_img = cv2.GaussianBlur(_edges(gray), (0, 0), 2)
    e_depth = cv2.GaussianBlur(_edges(np.log(np.where(depth > 0, depth, 1.0))) * valid, (0, 0), 2)
    return np.corrcoef(e_depth[valid], e_img[valid])[0, 1]


def test_registration_aligns_real_7scenes_depth_edges_with_image_edges(shared_data):
    root = shared_data / "7scenes_redkitchen_0-499"
    raw = open_sequence(root, register_depth=False)
    reg = open_sequence(root)
    assert reg.describe()["depth"] == "registered" and raw.describe()["depth"] == "raw"
    np.testing.assert_allclose(raw.depth_K, K_from_params(585, 585, 320, 240))
    np.testing.assert_allclose(reg.depth_K, reg.K)
    gains = []
    for i in (0, 100, 300):
        f_raw, f_reg = raw[i], reg[i]
        gray = cv2.cvtColor(f_reg.image, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255
        c_raw, c_reg = _edge_correlation(gray, f_raw.depth), _edge_correlation(gray, f_reg.depth)
        gains.append(c_reg - c_raw)
        assert c_reg > c_raw + 0.03, (i, c_raw, c_reg)
        # registration moves depth, it does not invent it: values come from the raw map
        assert np.isin(f_reg.depth[f_reg.depth > 0][:2000], f_raw.depth).all()
    assert np.mean(gains) > 0.08
