"""Augmentation: the K it returns is exact for the warped image (a bright dot lands where the new K
projects its 3-D point), flips included; draws are deterministic; colour jitter is one map for all."""

import numpy as np
import pytest

from training.data.augment import (
    AugmentParams,
    JitterParams,
    affine_matrix,
    apply_color_jitter,
    sample_params,
    scaled_size,
    transform_intrinsics,
    warp,
)
from training.data.config import AugmentConfig, ColorJitterConfig

# asymmetric, off-centre intrinsics so that a swapped axis or a flip about the wrong centre shows
K_SRC = np.array([[101.0, 0.0, 47.3], [0.0, 93.0, 41.8], [0.0, 0.0, 1.0]])
SRC_SIZE = (112, 90)  # cache size (W, H), anisotropic relative to the output
OUT_SIZE = (96, 64)


def _project(K, P):
    p = K @ P
    return p[:2] / p[2]


def _dot_image(size, centre, sigma=1.6):
    w, h = size
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    return np.exp(-((u - centre[0]) ** 2 + (v - centre[1]) ** 2) / (2 * sigma**2))


def _centroid(img, around, radius=6):
    w, h = img.shape[1], img.shape[0]
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    sel = (np.abs(u - around[0]) <= radius) & (np.abs(v - around[1]) <= radius)
    wgt = img * sel
    return np.array([(wgt * u).sum() / wgt.sum(), (wgt * v).sum() / wgt.sum()])


POINTS = [np.array([0.05, -0.04, 1.0]), np.array([-0.21, 0.11, 1.3]), np.array([0.3, 0.2, 2.0])]


@pytest.mark.parametrize("flip", [False, True])
@pytest.mark.parametrize("scale,crop", [(1.0, (0, 0)), (1.13, (3, 5)), (1.3, (20, 1))])
def test_dot_lands_where_new_K_projects(flip, scale, crop):
    params = AugmentParams(scale=scale, crop_x=crop[0], crop_y=crop[1], flip=flip)
    A = affine_matrix(params, SRC_SIZE, OUT_SIZE)
    K_out = transform_intrinsics(K_SRC, A, flip)
    assert K_out[0, 0] > 0 and K_out[1, 1] > 0  # a flip is a mirrored scene, not a negative focal length
    for P in POINTS:
        src = _dot_image(SRC_SIZE, _project(K_SRC, P)).astype(np.float32)
        out = warp(src, A, OUT_SIZE)
        # flipped images show the mirror image of the scene: the point (-X, Y, Z)
        P_seen = P * np.array([-1.0, 1.0, 1.0]) if flip else P
        expected = _project(K_out, P_seen)
        if not (3 <= expected[0] <= OUT_SIZE[0] - 4 and 3 <= expected[1] <= OUT_SIZE[1] - 4):
            continue  # cropped away
        found = _centroid(out, expected)
        np.testing.assert_allclose(found, expected, atol=0.06)


def test_flip_maps_cx_about_the_last_pixel():
    params = AugmentParams(scale=1.0, flip=True)
    A = affine_matrix(params, OUT_SIZE, OUT_SIZE)
    K_out = transform_intrinsics(K_SRC, A, True)
    assert K_out[0, 2] == pytest.approx(OUT_SIZE[0] - 1 - K_SRC[0, 2])
    assert K_out[1, 2] == pytest.approx(K_SRC[1, 2])
    # flipping twice is the identity on images
    img = np.random.default_rng(0).integers(0, 255, (OUT_SIZE[1], OUT_SIZE[0], 3), dtype=np.uint8)
    np.testing.assert_array_equal(warp(warp(img, A, OUT_SIZE), A, OUT_SIZE), img)
    np.testing.assert_array_equal(warp(img, A, OUT_SIZE), img[:, ::-1])


def test_scale_only_matches_scale_intrinsics():
    from depth.geometry import scale_intrinsics

    params = AugmentParams(scale=1.0)
    A = affine_matrix(params, SRC_SIZE, OUT_SIZE)
    np.testing.assert_allclose(
        transform_intrinsics(K_SRC, A, False),
        scale_intrinsics(K_SRC, OUT_SIZE[0] / SRC_SIZE[0], OUT_SIZE[1] / SRC_SIZE[1]),
        atol=1e-12,
    )


def test_sample_params_in_range_and_deterministic():
    cfg = AugmentConfig(scale_min=1.0, scale_max=1.2, hflip_prob=0.5)
    draws = [sample_params(np.random.default_rng([7, 0, i]), cfg, OUT_SIZE) for i in range(400)]
    for p in draws:
        assert 1.0 <= p.scale <= 1.2
        ws, hs = scaled_size(OUT_SIZE, p.scale)
        assert 0 <= p.crop_x <= ws - OUT_SIZE[0] and 0 <= p.crop_y <= hs - OUT_SIZE[1]
        assert p.jitter is None
    flips = np.mean([p.flip for p in draws])
    assert 0.4 < flips < 0.6
    assert len({(p.crop_x, p.crop_y) for p in draws}) > 50  # crops cover the range
    again = [sample_params(np.random.default_rng([7, 0, i]), cfg, OUT_SIZE) for i in range(400)]
    assert draws == again
    other_epoch = [sample_params(np.random.default_rng([7, 1, i]), cfg, OUT_SIZE) for i in range(400)]
    assert sum(a != b for a, b in zip(draws, other_epoch)) > 390


def test_no_flip_when_probability_zero():
    cfg = AugmentConfig(hflip_prob=0.0)
    assert not any(sample_params(np.random.default_rng(i), cfg, OUT_SIZE).flip for i in range(100))


def test_color_jitter_is_one_pointwise_map_for_all_frames():
    rng = np.random.default_rng(1)
    a = rng.random((20, 24, 3), dtype=np.float32)
    b = rng.random((20, 24, 3), dtype=np.float32)
    frames = np.stack([a, b, a])
    cfg = AugmentConfig(color_jitter=ColorJitterConfig(enabled=True, brightness=0.3, contrast=0.3, saturation=0.3, hue=0.05))
    p = sample_params(np.random.default_rng(3), cfg, OUT_SIZE)
    assert p.jitter is not None and p.jitter != JitterParams()
    out = apply_color_jitter(frames, p.jitter)
    assert out.dtype == np.float32 and out.shape == frames.shape
    assert out.min() >= 0.0 and out.max() <= 1.0
    np.testing.assert_allclose(out[0], out[2], atol=1e-6)  # same input pixels -> same output pixels
    assert np.abs(out[0] - a).mean() > 0.01  # it did change the colours
    # a pixel value shared by frames 0 and 1 gets the same colour in both
    frames[1, 0, 0] = frames[0, 5, 7]
    out = apply_color_jitter(frames, p.jitter)
    np.testing.assert_allclose(out[1, 0, 0], out[0, 5, 7], atol=1e-6)


def test_color_jitter_components():
    red = np.zeros((1, 2, 2, 3), np.float32)
    red[..., 0] = 0.8
    green = apply_color_jitter(red, JitterParams(hue=1 / 3))
    np.testing.assert_allclose(green[0, 0, 0], [0.0, 0.8, 0.0], atol=1e-5)
    grey = np.full((1, 2, 2, 3), 0.4, np.float32)
    np.testing.assert_allclose(apply_color_jitter(grey, JitterParams(brightness=1.5)), 0.6, atol=1e-6)
    np.testing.assert_allclose(apply_color_jitter(grey, JitterParams(saturation=0.0)), grey, atol=1e-6)
    assert apply_color_jitter(grey, None) is grey
