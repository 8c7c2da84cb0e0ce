"""Pyramids, gradients and sampling of the direct aligner: conventions pinned against depth.geometry."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

from depth.geometry import sample, scale_intrinsics
from vo.align import pyramid

_spec = importlib.util.spec_from_file_location("vo_align_scenes", Path(__file__).with_name("align_scenes.py"))
scenes = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(scenes)


def test_bilinear_gather_equals_grid_sample_align_corners():
    rng = np.random.default_rng(0)
    h, w = 21, 34
    stack = rng.random((h, w, 3)).astype(np.float32)
    u = rng.uniform(-2, w + 1, 500).astype(np.float32)
    v = rng.uniform(-2, h + 1, 500).astype(np.float32)
    u[:4] = [0, w - 1, 3, w - 1]  # exact borders are inside
    v[:4] = [0, h - 1, h - 1, 5]
    corners, weights, inside = pyramid.bilinear_gather(stack, u, v)
    vals = np.einsum("nkc,nk->nc", corners, weights)
    # the same normalisation as depth.geometry.pixels_to_grid (which takes dense maps of the image size)
    grid = torch.from_numpy(np.stack([2 * u / (w - 1) - 1, 2 * v / (h - 1) - 1], -1)[None, None])
    ref = sample(torch.from_numpy(stack).permute(2, 0, 1)[None], grid)[0, :, 0].T.numpy()
    np.testing.assert_allclose(vals[inside], ref[inside], atol=1e-5)
    assert inside[:4].all()
    expect_inside = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    np.testing.assert_array_equal(inside, expect_inside)
    _, _, inside_nan = pyramid.bilinear_gather(stack, np.array([np.nan], np.float32), np.array([1.0], np.float32))
    assert not inside_nan[0]


def test_downsampled_image_matches_a_render_with_scaled_intrinsics():
    # A 2x2 box filter puts coarse pixel i at fine 2i + 0.5: K follows scale_intrinsics(K, 0.5, 0.5).
    scene = scenes.Scene()
    T = scenes.pose((0, 0, 0), (0, 0, 0))
    fine = scene.render(T, K_=scenes.K, h=240, w=320)
    K_half = scale_intrinsics(scenes.K, 0.5, 0.5)
    coarse = scene.render(T, K_=K_half, h=120, w=160)
    down = pyramid.downsample_image(pyramid.to_gray(fine.image))
    want = pyramid.to_gray(coarse.image)
    err = np.abs(down - want)[2:-2, 2:-2].mean()
    # the classic half-pixel mistake (K / 2, cv2.pyrDown's convention) renders visibly different
    K_naive = scenes.K.copy()
    K_naive[:2] /= 2
    naive = pyramid.to_gray(scene.render(T, K_=K_naive, h=120, w=160).image)
    err_naive = np.abs(down - naive)[2:-2, 2:-2].mean()
    assert err < 0.012 and err_naive > 2 * err, (err, err_naive)
    np.testing.assert_allclose(pyramid.intrinsics_pyramid(scenes.K, 2)[1], K_half)


def test_downsample_depth_keeps_planes_and_drops_edges():
    d = np.full((8, 8), 2.0, np.float32)
    d[:, 4:] = 3.0  # an edge between blocks: both sides stay
    d[0, 0] = 0.0  # one invalid pixel: the mean of the other three
    d[5, 2] = 2.5  # a jump inside a block (> 10 %): invalid
    out = pyramid.downsample_depth(d)
    assert out.shape == (4, 4)
    assert out[0, 0] == pytest.approx(2.0) and out[0, 3] == pytest.approx(3.0)
    assert out[2, 1] == 0.0
    assert np.all(pyramid.downsample_depth(np.zeros((4, 6), np.float32)) == 0)
    assert pyramid.downsample_depth(np.ones((5, 7), np.float32)).shape == (2, 3)  # odd sizes crop


def test_depth_gradients_on_a_ramp_and_at_edges():
    u = np.arange(20, dtype=np.float32)
    d = np.tile(2.0 + 0.01 * u, (10, 1))
    d[:, 15:] += 1.0  # a depth edge
    d[5, 5] = 0.0  # a hole
    gx, gy, usable = pyramid.depth_gradients(d)
    assert usable[3, 8] and gx[3, 8] == pytest.approx(0.01, abs=1e-6) and gy[3, 8] == pytest.approx(0.0, abs=1e-6)
    assert not usable[3, 14] and not usable[3, 15]  # both sides of the edge
    assert not usable[5, 5] and not usable[5, 6] and not usable[4, 5]  # the hole and its neighbours
    assert not usable[0].any() and not usable[:, 0].any()  # border
    assert np.all(gx[~usable] == 0)


def test_gray_and_depth_inputs():
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 0] = 255
    g = pyramid.to_gray(rgb)
    assert g.dtype == np.float32 and g.max() == pytest.approx(0.299, abs=2e-3)
    np.testing.assert_allclose(pyramid.to_gray(rgb.astype(np.float32) / 255), g, atol=2e-3)
    with pytest.raises(ValueError, match="image"):
        pyramid.to_gray(np.zeros((4, 5, 2)))
    d = pyramid.clean_depth(np.array([[np.nan, -1.0, 0.5, 20.0]]), max_depth=10.0)
    np.testing.assert_array_equal(d, [[0, 0, 0.5, 0]])
    with pytest.raises(ValueError, match="depth"):
        pyramid.clean_depth(np.zeros((2, 2, 2)), 10.0)
