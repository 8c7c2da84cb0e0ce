"""Normal matching L_N: scale invariant, > 0 for a different shape; normals of a plane are constant."""

import torch

from depth import geometry as g
from training.losses.normals import normal_matching_loss, normal_validity, pseudo_depth_valid

H, W = 12, 16
K = torch.tensor([[20.0, 0.0, 7.3], [0.0, 15.0, 5.6], [0.0, 0.0, 1.0]], dtype=torch.float64)[None]


def plane_depth(a=0.3, b=-0.2, c=4.0):
    """Depth of the plane z = c + a x + b y seen through K: z = c / (1 - a x_n - b y_n)."""
    rays = torch.linalg.inv(K[0]) @ g.pixel_grid(H, W, dtype=torch.float64)
    return (c / (1 - a * rays[0] - b * rays[1])).reshape(1, 1, H, W)


def bumpy_depth():
    d = plane_depth()
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    return d + 0.3 * torch.exp(-((u - 8) ** 2 + (v - 6) ** 2) / 8)


def test_normals_of_a_plane_are_constant():
    n = g.depth_to_normals(plane_depth(), K)
    torch.testing.assert_close(n, n[..., :1, :1].expand_as(n), atol=1e-9, rtol=0)
    expected = torch.tensor([0.3, -0.2, -1.0], dtype=torch.float64)
    torch.testing.assert_close(n[0, :, 0, 0], expected / expected.norm())


def test_zero_up_to_scale_and_positive_for_a_different_shape():
    pseudo = bumpy_depth()
    n_pseudo = g.depth_to_normals(pseudo, K)
    # a prediction equal to the pseudo-depth up to scale: no loss (the teacher's scale is unknown)
    assert normal_matching_loss(g.depth_to_normals(2.7 * pseudo, K), n_pseudo) < 1e-12
    # a plane where the teacher has a bump: loss
    assert normal_matching_loss(g.depth_to_normals(plane_depth(), K), n_pseudo) > 0.02
    # a shift is not invariant (accepted by the method)
    assert normal_matching_loss(g.depth_to_normals(pseudo + 2.0, K), n_pseudo) > 1e-3


def test_equals_mean_absolute_difference_and_skips_invalid_pseudo_depth():
    gen = torch.Generator().manual_seed(0)
    n1 = torch.nn.functional.normalize(torch.randn(1, 3, H, W, generator=gen, dtype=torch.float64), dim=1)
    n2 = torch.nn.functional.normalize(torch.randn(1, 3, H, W, generator=gen, dtype=torch.float64), dim=1)
    torch.testing.assert_close(normal_matching_loss(n1, n2), (n1 - n2).abs().mean())
    pseudo = bumpy_depth()
    pseudo[0, 0, 3, 4] = 0.0  # hole in the pseudo-depth
    pseudo[0, 0, 7, 9] = float("nan")
    ok = normal_validity(pseudo_depth_valid(pseudo))
    # the hole spoils its own normal and those of its left and upper neighbours
    assert not ok[0, 0, 3, 4] and not ok[0, 0, 3, 3] and not ok[0, 0, 2, 4] and ok[0, 0, 3, 5] and ok[0, 0, 4, 4]
    assert ok.sum() == H * W - 6
    n2 = n2.clone()
    n2[~ok.expand_as(n2)] = float("nan")  # whatever is there is never read
    masked = normal_matching_loss(n1, n2, ok)
    expected = (n1 - n2).abs()[ok.expand_as(n1)].mean()
    torch.testing.assert_close(masked, expected)


def test_gradcheck_through_depth_to_normals():
    pseudo_normals = g.depth_to_normals(bumpy_depth()[..., :5, :6], K)
    depth = (plane_depth()[..., :5, :6] + 0.05 * torch.rand(1, 1, 5, 6, dtype=torch.float64)).requires_grad_()
    fn = lambda d: normal_matching_loss(g.depth_to_normals(d, K), pseudo_normals)  # noqa: E731
    assert torch.autograd.gradcheck(fn, (depth,))
