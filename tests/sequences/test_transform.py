"""The frame pipeline: crop/resize keeps image, depth and K consistent (pixel-centre exact)."""

import numpy as np
import pytest

from sequences.camera import Sensor
from sequences.intrinsics import K_from_params
from sequences.transform import FrameTransform

K = K_from_params(151.3, 139.7, 83.4, 57.9)  # asymmetric
SRC = (160, 120)


def _sensor(**kw):
    return Sensor(K=K.copy(), K_source="test", depth_scale=1000.0, **kw)


@pytest.mark.parametrize("out, crop", [((100, 60), "center"), ((80, 60), "center"), ((64, 64), "center"), ((200, 90), "none"), ((96, 72), (10, 4, 120, 90))])
def test_projected_dot_lands_where_K_says(out, crop):
    tf = FrameTransform(_sensor(), SRC, SRC, out, crop)
    X = np.array([0.11, -0.07, 1.3])  # a 3-D point
    p = K @ X
    u, v = p[:2] / p[2]
    vv, uu = np.mgrid[0 : SRC[1], 0 : SRC[0]]
    img = 255 * np.exp(-((uu - u) ** 2 + (vv - v) ** 2) / (2 * 3.0**2))
    rgb = np.repeat(img.astype(np.uint8)[..., None], 3, 2)
    res = tf.image(rgb)[..., 0].astype(np.float64)
    assert res.shape == (out[1], out[0])
    q = tf.K @ X
    eu, ev = q[:2] / q[2]
    vv, uu = np.mgrid[0 : out[1], 0 : out[0]]
    w = res * (np.hypot(uu - eu, vv - ev) < 8 * max(out[0] / SRC[0], out[1] / SRC[1]) + 2)
    cu, cv = (w * uu).sum() / w.sum(), (w * vv).sum() / w.sum()
    assert np.hypot(cu - eu, cv - ev) < 0.15, ((cu, cv), (eu, ev))


@pytest.mark.parametrize("out, crop", [((80, 60), "center"), ((100, 60), "center"), ((240, 180), "center"), ((96, 72), (10, 4, 120, 90))])
def test_depth_nearest_sampling_is_pixel_centre_aligned(out, crop):
    # depth = source column index + 1: after crop/resize each pixel must hold the column whose
    # centre is nearest to where K's rule maps it back, u = (u' + 0.5) / s - 0.5 + x0
    tf = FrameTransform(_sensor(), SRC, SRC, out, crop)
    cols = np.tile(np.arange(SRC[0], dtype=np.float32) + 1, (SRC[1], 1))
    res = tf.depth(cols)
    x0, _, w, _ = tf.rgb_plan.box
    sx = out[0] / w
    back = (np.arange(out[0]) + 0.5) / sx - 0.5 + x0
    assert np.all(np.abs(res[0] - 1 - back) <= 0.5 + 1e-6)
    assert set(np.unique(res)) <= set(cols[0])  # never interpolated
    # and K's principal point moved consistently with the same rule
    assert tf.K[0, 2] == pytest.approx((K[0, 2] - x0 + 0.5) * sx - 0.5)


def test_identity_is_a_no_op():
    tf = FrameTransform(_sensor(), SRC, SRC, None)
    rgb = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    assert tf.image(rgb) is rgb and tf.size == SRC
    np.testing.assert_array_equal(tf.K, K)


def test_float_images_and_masks():
    tf = FrameTransform(_sensor(), SRC, None, (80, 60), image_dtype="float32")
    rgb = np.full((120, 160, 3), 255, np.uint8)
    out = tf.image(rgb)
    assert out.dtype == np.float32 and np.allclose(out, 1.0)
    mask = np.zeros((120, 160), bool)
    mask[20:40, 30:70] = True
    m = tf.mask(mask)
    assert m.dtype == bool and m.shape == (60, 80) and m.sum() == 10 * 20
