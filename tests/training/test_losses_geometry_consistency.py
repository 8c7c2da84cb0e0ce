"""Geometry consistency: D_diff = |D_ab - D'_b| / (D_ab + D'_b) in [0, 1]; M_s = 1 - D_diff."""

import torch

from training.losses.geometry_consistency import depth_inconsistency, geometry_consistency_loss, self_discovered_mask


def test_zero_for_consistent_depths_and_in_unit_interval():
    d = torch.rand(2, 1, 6, 7) * 5 + 0.5
    torch.testing.assert_close(depth_inconsistency(d, d), torch.zeros_like(d))
    gen = torch.Generator().manual_seed(0)
    a = torch.rand(3, 1, 10, 10, generator=gen) * 50 + 0.1
    b = torch.rand(3, 1, 10, 10, generator=gen) * 50
    b[0, 0, 0, 0] = 0.0  # projected outside, zero-padded sample
    diff = depth_inconsistency(a, b)
    assert (diff >= 0).all() and (diff <= 1).all()
    assert diff[0, 0, 0, 0] == 1.0  # nothing sampled: maximally inconsistent
    # the formula, and scale invariance (it is a relative difference)
    torch.testing.assert_close(diff, (a - b).abs() / (a + b))
    torch.testing.assert_close(depth_inconsistency(3 * a, 3 * b), diff)


def test_mask_and_loss_over_valid_pixels():
    a = torch.full((1, 1, 2, 2), 2.0)
    b = torch.tensor([[[[2.0, 6.0], [2.0, 2.0]]]])  # one pixel disagrees: D_diff = 4 / 8
    diff = depth_inconsistency(a, b)
    torch.testing.assert_close(self_discovered_mask(diff), torch.tensor([[[[1.0, 0.5], [1.0, 1.0]]]]))
    valid = torch.tensor([[[[True, True], [False, False]]]])
    torch.testing.assert_close(geometry_consistency_loss(diff, valid), torch.tensor(0.25))
    torch.testing.assert_close(geometry_consistency_loss(diff, torch.zeros_like(valid)), torch.tensor(0.0))


def test_points_behind_the_camera_stay_finite():
    a = torch.tensor([[[[-1.0, 0.0, 1e-9]]]], requires_grad=True)
    b = torch.zeros(1, 1, 1, 3)
    diff = depth_inconsistency(a, b)
    diff.sum().backward()
    assert torch.isfinite(diff).all() and torch.isfinite(a.grad).all()


def test_gradcheck():
    gen = torch.Generator().manual_seed(1)
    a = (torch.rand(1, 1, 4, 5, generator=gen, dtype=torch.float64) + 0.5).requires_grad_()
    b = (torch.rand(1, 1, 4, 5, generator=gen, dtype=torch.float64) + 0.5).requires_grad_()
    assert torch.autograd.gradcheck(depth_inconsistency, (a, b))
