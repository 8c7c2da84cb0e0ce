"""scale_intrinsics: the pixel-centre resize rule, on numpy and torch, written out by hand here."""

import numpy as np
import torch

from scvo_base.intrinsics import scale_intrinsics

K = np.array([[612.3, 1.5, 301.7], [0.0, 587.9, 251.2], [0.0, 0.0, 1.0]])  # asymmetric, with skew


def _by_hand(K, sx, sy):
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    return np.array([[fx * sx, s * sx, (cx + 0.5) * sx - 0.5], [0, fy * sy, (cy + 0.5) * sy - 0.5], [0, 0, 1]])


def test_numpy_and_torch_follow_the_rule():
    for sx, sy in [(0.5, 0.5), (320 / 640, 256 / 480), (1.7, 0.3)]:
        np.testing.assert_allclose(scale_intrinsics(K, sx, sy), _by_hand(K, sx, sy), rtol=0, atol=1e-12)
        out = scale_intrinsics(torch.tensor(K), sx, sy)
        assert isinstance(out, torch.Tensor)
        np.testing.assert_allclose(out.numpy(), _by_hand(K, sx, sy), rtol=0, atol=1e-12)


def test_dtypes_batches_and_no_aliasing():
    K32 = K.astype(np.float32)
    assert scale_intrinsics(K32, 0.5, 0.5).dtype == np.float32  # floating dtype kept
    assert scale_intrinsics(K.round().astype(int).tolist(), 0.5, 0.5).dtype == np.float64  # lists/ints -> float64
    assert scale_intrinsics(torch.tensor(K32), 0.5, 0.5).dtype == torch.float32
    batch = np.stack([K, 2 * K])
    batch[1, 2] = [0, 0, 1]
    out = scale_intrinsics(batch, 0.5, 0.25)
    np.testing.assert_allclose(out[1], _by_hand(batch[1], 0.5, 0.25), atol=1e-12)
    K_in = K.copy()
    scale_intrinsics(K_in, 3.0, 3.0)
    np.testing.assert_array_equal(K_in, K)  # input untouched
