"""SSIM map of the SC-Depth family: box (average-pooling) window with reflection padding.

SSIM(x, y) = (2 mu_x mu_y + C1)(2 sigma_xy + C2) / ((mu_x^2 + mu_y^2 + C1)(sigma_x^2 + sigma_y^2 + C2)),
means and (co)variances over a ``window`` x ``window`` box, C1 = 0.01^2, C2 = 0.03^2 (images in [0, 1]).
kornia.metrics.ssim uses a Gaussian window, so it is a different function; this one is written on
``avg_pool2d`` and pools every moment it needs in one call. Moments of an image compared with several
others (the target against every warped reference) can be computed once with ``local_moments``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

C1 = 0.01**2
C2 = 0.03**2


@dataclass
class Moments:
    """Local mean and variance of an image (B, C, H, W) over a box window."""

    mean: torch.Tensor
    var: torch.Tensor
    window: int


def _box_mean(x: torch.Tensor, window: int) -> torch.Tensor:
    """Box-window mean with reflection padding. A depthwise conv in channels-last layout: the same
    numbers as ``avg_pool2d`` (up to float rounding) at ~1.6x less forward + backward CPU time
    (benches/bench_losses.py)."""
    if window < 1 or window % 2 == 0:
        raise ValueError(f"SSIM window must be a positive odd integer, got {window}")
    pad = window // 2
    c = x.shape[1]
    kernel = torch.full((c, 1, window, window), 1.0 / (window * window), dtype=x.dtype, device=x.device)
    padded = F.pad(x, (pad, pad, pad, pad), mode="reflect").contiguous(memory_format=torch.channels_last)
    return F.conv2d(padded, kernel, groups=c).contiguous()


def local_moments(x: torch.Tensor, window: int = 3) -> Moments:
    """Box-window mean and variance of x; reuse them for every SSIM that has x on one side."""
    c = x.shape[1]
    pooled = _box_mean(torch.cat([x, x * x], dim=1), window)
    mean = pooled[:, :c]
    return Moments(mean, pooled[:, c:] - mean * mean, window)


def _check_moments(m: Moments | None, x: torch.Tensor, window: int, name: str) -> None:
    if m is not None and (m.window != window or m.mean.shape != x.shape):
        raise ValueError(
            f"{name} were computed for shape {tuple(m.mean.shape)} window {m.window}, "
            f"expected {tuple(x.shape)} window {window}"
        )


def ssim_map(
    x: torch.Tensor,
    y: torch.Tensor,
    window: int = 3,
    x_moments: Moments | None = None,
    y_moments: Moments | None = None,
) -> torch.Tensor:
    """Per-pixel, per-channel SSIM of x and y (B, C, H, W) -> (B, C, H, W), in [-1, 1]."""
    if x.shape != y.shape:
        raise ValueError(f"SSIM needs images of one shape, got {tuple(x.shape)} and {tuple(y.shape)}")
    _check_moments(x_moments, x, window, "x_moments")
    _check_moments(y_moments, y, window, "y_moments")
    c = x.shape[1]
    # one pooling call for every moment not given
    parts = [x * y]
    if x_moments is None:
        parts += [x, x * x]
    if y_moments is None:
        parts += [y, y * y]
    pooled = _box_mean(torch.cat(parts, dim=1), window).split(c, dim=1)
    e_xy, rest = pooled[0], list(pooled[1:])
    if x_moments is None:
        mu_x, e_xx = rest.pop(0), rest.pop(0)
        var_x = e_xx - mu_x * mu_x
    else:
        mu_x, var_x = x_moments.mean, x_moments.var
    if y_moments is None:
        mu_y, e_yy = rest.pop(0), rest.pop(0)
        var_y = e_yy - mu_y * mu_y
    else:
        mu_y, var_y = y_moments.mean, y_moments.var
    cov = e_xy - mu_x * mu_y
    num = (2 * mu_x * mu_y + C1) * (2 * cov + C2)
    den = (mu_x * mu_x + mu_y * mu_y + C1) * (var_x + var_y + C2)
    return num / den
