"""Photometric error: lambda = 0.15 on L1, 0.85 on (1 - SSIM) / 2, channel mean."""

import pytest
import torch

from training.losses.photometric import photometric_error
from training.losses.ssim import ssim_map


def test_zero_for_identical_images_and_positive_otherwise():
    gen = torch.Generator().manual_seed(0)
    a, b = torch.rand(2, 2, 3, 9, 12, generator=gen)
    e = photometric_error(a, a)
    assert e.shape == (2, 1, 9, 12)
    torch.testing.assert_close(e, torch.zeros_like(e), atol=1e-6, rtol=0)
    assert (photometric_error(a, b) > 0).all()


def test_equals_the_formula():
    gen = torch.Generator().manual_seed(1)
    a, b = torch.rand(2, 1, 3, 8, 8, generator=gen, dtype=torch.float64)
    expected = (0.15 * (a - b).abs() + 0.85 * ((1 - ssim_map(a, b, 3)) / 2).clamp(0, 1)).mean(1, keepdim=True)
    torch.testing.assert_close(photometric_error(a, b), expected)
    # lambda = 1: plain L1, no SSIM
    torch.testing.assert_close(photometric_error(a, b, l1_weight=1.0), (a - b).abs().mean(1, keepdim=True))
    with pytest.raises(ValueError, match="l1_weight"):
        photometric_error(a, b, l1_weight=1.5)


def test_grows_with_the_misalignment():
    gen = torch.Generator().manual_seed(2)
    img = torch.rand(1, 3, 16, 40, generator=gen)
    img = torch.nn.functional.avg_pool2d(img, 3, 1, 1)  # a little spatial correlation
    errs = [photometric_error(img[..., 4:36], img[..., 4 + s : 36 + s]).mean() for s in range(4)]
    assert errs[0] < 1e-6 and all(x < y for x, y in zip(errs, errs[1:]))


def test_gradcheck():
    gen = torch.Generator().manual_seed(3)
    a = torch.rand(1, 3, 5, 6, generator=gen, dtype=torch.float64, requires_grad=True)
    b = torch.rand(1, 3, 5, 6, generator=gen, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(photometric_error, (a, b))
