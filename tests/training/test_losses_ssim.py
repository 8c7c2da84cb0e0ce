"""SSIM: box window, reflection padding, C1 = 0.01^2, C2 = 0.03^2, checked against a literal loop."""

import numpy as np
import pytest
import torch

from training.losses.ssim import C1, C2, local_moments, ssim_map


def _literal_ssim(x: np.ndarray, y: np.ndarray, window: int) -> np.ndarray:
    """Windowed SSIM written out pixel by pixel (population variances, reflect padding)."""
    r = window // 2
    xp = np.pad(x, ((0, 0), (r, r), (r, r)), mode="reflect")
    yp = np.pad(y, ((0, 0), (r, r), (r, r)), mode="reflect")
    out = np.zeros_like(x)
    for c in range(x.shape[0]):
        for i in range(x.shape[1]):
            for j in range(x.shape[2]):
                a = xp[c, i : i + window, j : j + window].ravel()
                b = yp[c, i : i + window, j : j + window].ravel()
                ma, mb = a.mean(), b.mean()
                va, vb = ((a - ma) ** 2).mean(), ((b - mb) ** 2).mean()
                cov = ((a - ma) * (b - mb)).mean()
                out[c, i, j] = (2 * ma * mb + C1) * (2 * cov + C2) / ((ma**2 + mb**2 + C1) * (va + vb + C2))
    return out


@pytest.mark.parametrize("window", [3, 7])
def test_matches_literal_windowed_ssim(window):
    gen = torch.Generator().manual_seed(0)
    x = torch.rand(1, 2, 9, 11, generator=gen, dtype=torch.float64)
    y = (x + 0.2 * torch.rand(1, 2, 9, 11, generator=gen, dtype=torch.float64)).clamp(0, 1)
    ours = ssim_map(x, y, window)[0].numpy()
    np.testing.assert_allclose(ours, _literal_ssim(x[0].numpy(), y[0].numpy(), window), atol=1e-12)


def test_identical_images_give_one_and_shape_is_kept():
    x = torch.rand(2, 3, 12, 10)
    s = ssim_map(x, x)
    assert s.shape == x.shape
    torch.testing.assert_close(s, torch.ones_like(s), atol=1e-5, rtol=0)


def test_symmetric_and_lower_for_different_images():
    gen = torch.Generator().manual_seed(1)
    x, y = torch.rand(2, 1, 3, 16, 16, generator=gen)
    torch.testing.assert_close(ssim_map(x, y), ssim_map(y, x))
    assert ssim_map(x, y).mean() < 0.5 < ssim_map(x, x).mean()


def test_precomputed_moments_give_the_same_map():
    gen = torch.Generator().manual_seed(2)
    x, y = torch.rand(2, 2, 3, 10, 14, generator=gen)
    full = ssim_map(x, y, 3)
    torch.testing.assert_close(ssim_map(x, y, 3, x_moments=local_moments(x, 3)), full)
    torch.testing.assert_close(ssim_map(x, y, 3, local_moments(x, 3), local_moments(y, 3)), full)
    with pytest.raises(ValueError, match="window"):
        ssim_map(x, y, 3, x_moments=local_moments(x, 5))


def test_bad_window_and_shapes():
    x = torch.rand(1, 3, 8, 8)
    with pytest.raises(ValueError, match="odd"):
        ssim_map(x, x, 4)
    with pytest.raises(ValueError, match="one shape"):
        ssim_map(x, x[..., :7])


def test_gradcheck():
    gen = torch.Generator().manual_seed(3)
    x = torch.rand(1, 2, 5, 6, generator=gen, dtype=torch.float64, requires_grad=True)
    y = torch.rand(1, 2, 5, 6, generator=gen, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: ssim_map(a, b, 3), (x, y))
