"""vo.geometry (numpy) against depth.geometry (torch, the training side's reference): the same
points, pixels, depths, validity and nearest samples on random depth maps, poses and intrinsics
(with skew), including points behind the camera and on the image border."""

import numpy as np
import pytest
import torch

from depth import geometry as tg
from vo import geometry as ng


def _pose(rng, angle=0.2, trans=0.3):
    w = rng.normal(size=3)
    w *= angle / np.linalg.norm(w)
    th = np.linalg.norm(w)
    k = w / th
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx
    T[:3, 3] = rng.normal(size=3) * trans
    return T


K = np.array([[60.0, 0.5, 31.7], [0.0, 58.0, 23.4], [0.0, 0.0, 1.0]])  # for 64x48 images, with skew


@pytest.fixture
def depth():
    rng = np.random.default_rng(0)
    d = rng.uniform(0.5, 4.0, size=(48, 64)).astype(np.float32)
    d[rng.random(d.shape) < 0.1] = 0
    return d


def test_backproject_and_project_match_torch(depth):
    X = ng.backproject(depth, K)
    Xt = tg.backproject(torch.from_numpy(depth)[None, None], torch.as_tensor(K, dtype=torch.float32))[0]
    np.testing.assert_allclose(X, Xt.permute(1, 2, 0).numpy(), rtol=1e-5, atol=1e-5)
    u, v, z = ng.project(X, K)
    ok = z > 1e-3
    vv, uu = np.mgrid[0:48, 0:64]
    np.testing.assert_allclose(u[ok], uu[ok], atol=1e-3)  # a round trip lands on the pixel centres
    np.testing.assert_allclose(v[ok], vv[ok], atol=1e-3)
    P = ng.backproject_pixels(uu[ok], vv[ok], depth[ok], K)
    np.testing.assert_allclose(P, X[ok], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reprojection_and_nearest_sample_match_torch(depth, seed):
    rng = np.random.default_rng(seed)
    T = _pose(rng, angle=0.3, trans=0.3 + 0.2 * seed)  # large enough that some points leave the image or go behind
    r = ng.reproject_depth(depth, T, K)
    rt = tg.reproject(
        torch.from_numpy(depth)[None, None], torch.as_tensor(T, dtype=torch.float32)[None], torch.as_tensor(K, dtype=torch.float32)
    )
    valid_t = rt.valid[0, 0].numpy() > 0
    assert 0.05 < valid_t.mean() < 0.95, valid_t.mean()  # a real test of the validity rule
    np.testing.assert_allclose(r.z, rt.depth_in_ref[0, 0].numpy(), rtol=1e-5, atol=1e-5)
    # validity equal except for float rounding at the 1e-3 tolerances
    near_edge = (np.abs(r.u + 1e-3) < 1e-3) | (np.abs(r.u - 63.001) < 1e-3) | (np.abs(r.v + 1e-3) < 1e-3) | (np.abs(r.v - 47.001) < 1e-3)
    assert np.all((r.valid == valid_t) | near_edge)
    np.testing.assert_allclose(r.u[r.valid], rt.pix[0, 0].numpy()[r.valid], atol=2e-3)
    np.testing.assert_allclose(r.v[r.valid], rt.pix[0, 1].numpy()[r.valid], atol=2e-3)
    img = rng.uniform(1, 2, size=depth.shape).astype(np.float32)
    s = ng.sample_nearest(img, r.u, r.v, r.valid)
    st = tg.sample(torch.from_numpy(img)[None, None], rt.grid, mode="nearest")[0, 0].numpy()
    # the same pixel wherever the rounding is not a tie within float error
    frac_u, frac_v = np.abs(r.u % 1 - 0.5), np.abs(r.v % 1 - 0.5)
    clear = r.valid & valid_t & (frac_u > 1e-3) & (frac_v > 1e-3)
    assert clear.sum() > 100
    np.testing.assert_array_equal(s[clear], st[clear])
    assert np.all(s[~r.valid] == 0)


def test_sample_nearest_is_zero_outside_and_handles_nan():
    img = np.arange(12, dtype=np.float32).reshape(3, 4) + 1
    u = np.array([0.0, 3.0, 3.4, -0.6, np.nan, 1.5, 2.5])
    v = np.array([0.0, 2.0, 1.6, 0.0, 0.0, 0.0, 0.0])
    with np.errstate(invalid="raise"):
        s = ng.sample_nearest(img, u, v)
    np.testing.assert_array_equal(s, [1, 12, 12, 0, 0, 3, 3])  # ties to even: 1.5 -> 2, 2.5 -> 2


def test_transform_points_and_shape_errors():
    rng = np.random.default_rng(3)
    T = _pose(rng)
    p = rng.normal(size=(10, 3)).astype(np.float32)
    np.testing.assert_allclose(ng.transform_points(T, p), p @ T[:3, :3].T + T[:3, 3], rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="T must be"):
        ng.transform_points(np.eye(3), p)
    with pytest.raises(ValueError, match="depth must be"):
        ng.backproject(np.zeros((2, 3, 4)), K)


def test_sample_nearest_remap_path_equals_the_numpy_path():
    rng = np.random.default_rng(5)
    img = rng.uniform(0, 5, size=(30, 40)).astype(np.float32)
    u = rng.uniform(-3, 43, size=(20, 25)).astype(np.float32)
    v = rng.uniform(-3, 33, size=(20, 25)).astype(np.float32)
    u[0, :5] = [0.5, 1.5, 2.5, -0.5, 39.5]  # ties
    u[1, 0] = np.nan
    valid = rng.random(u.shape) < 0.8
    fast = ng.sample_nearest(img, u, v, valid)  # cv2.remap (2-D float32 maps)
    slow = ng.sample_nearest(img, u.ravel(), v.ravel(), valid.ravel()).reshape(u.shape)  # numpy (1-D)
    np.testing.assert_array_equal(fast, slow)
