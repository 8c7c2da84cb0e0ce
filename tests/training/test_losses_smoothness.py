"""Edge-aware smoothness on mean-normalised depth: method.md's squared formula (and the code's |.|)."""

import torch

from training.losses.smoothness import edge_aware_smoothness, image_gradients


def _literal(depth, img, squared):
    d = depth / depth.mean(dim=(2, 3), keepdim=True)
    total = 0.0
    for dim in (3, 2):
        n = d.shape[dim] - 1
        dd = (d.narrow(dim, 1, n) - d.narrow(dim, 0, n)).abs()
        di = (img.narrow(dim, 1, n) - img.narrow(dim, 0, n)).abs().mean(1, keepdim=True)
        term = dd * torch.exp(-di)
        total = total + (term**2 if squared else term).mean()
    return total


def test_matches_the_formula():
    gen = torch.Generator().manual_seed(0)
    depth = torch.rand(2, 1, 7, 9, generator=gen, dtype=torch.float64) + 0.5
    img = torch.rand(2, 3, 7, 9, generator=gen, dtype=torch.float64)
    for squared in (True, False):
        torch.testing.assert_close(edge_aware_smoothness(depth, img, squared), _literal(depth, img, squared))
    torch.testing.assert_close(edge_aware_smoothness(depth, img, img_gradients=image_gradients(img)), _literal(depth, img, True))


def test_zero_for_constant_depth_and_scale_invariant():
    img = torch.rand(1, 3, 8, 8)
    assert edge_aware_smoothness(torch.full((1, 1, 8, 8), 3.0), img) == 0
    depth = torch.rand(1, 1, 8, 8) + 1
    torch.testing.assert_close(edge_aware_smoothness(7.5 * depth, img), edge_aware_smoothness(depth, img))


def test_a_depth_step_costs_less_at_an_image_edge():
    depth = torch.ones(1, 1, 8, 8)
    depth[..., 4:] = 2.0  # vertical depth edge between columns 3 and 4
    flat = torch.full((1, 3, 8, 8), 0.5)
    edge_here = flat.clone()
    edge_here[..., 4:] = 1.0  # image edge at the same place
    edge_elsewhere = flat.clone()
    edge_elsewhere[..., 2:] = 1.0
    on = edge_aware_smoothness(depth, edge_here)
    off = edge_aware_smoothness(depth, edge_elsewhere)
    assert on < off and torch.isclose(off, edge_aware_smoothness(depth, flat))


def test_gradcheck():
    gen = torch.Generator().manual_seed(1)
    depth = (torch.rand(1, 1, 5, 6, generator=gen, dtype=torch.float64) + 0.5).requires_grad_()
    img = torch.rand(1, 3, 5, 6, generator=gen, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda d: edge_aware_smoothness(d, img), (depth,))
