"""Edge-aware relative normal loss: 0 for identical geometry up to scale, > 0 across a missed crease."""

import torch

from depth import geometry as g
from training.losses.relative_normal import relative_normal_loss
from training.losses.sampling import PointPairs, edge_guided_pairs

H, W = 24, 32
K = torch.tensor([[30.0, 0.0, 15.3], [0.0, 25.0, 11.6], [0.0, 0.0, 1.0]], dtype=torch.float64)[None]


def _depth_of(surface_z):
    """Depth map of the surface z = f(x_n) along each ray, solved by fixed-point iteration."""
    rays = (torch.linalg.inv(K[0]) @ g.pixel_grid(H, W, dtype=torch.float64)).reshape(3, H, W)
    z = torch.full((H, W), 4.0, dtype=torch.float64)
    for _ in range(60):
        z = surface_z(z * rays[0], z * rays[1])
    return z[None, None]


def roof():  # two planes meeting at x = 0 (a crease in the middle of the image)
    return _depth_of(lambda x, y: 4.0 + 0.5 * x.abs())


def tilted():
    return _depth_of(lambda x, y: 4.0 + 0.3 * x - 0.2 * y)


def _crease_image():
    """The image edge sits on the crease, as at an object boundary."""
    img = torch.full((1, 3, H, W), 0.3, dtype=torch.float64)
    img[..., 16:] = 0.8
    return img


def test_zero_for_identical_geometry_up_to_scale():
    pseudo = roof()
    pairs = edge_guided_pairs(_crease_image(), 100, generator=torch.Generator().manual_seed(0))
    n_pseudo = g.depth_to_normals(pseudo, K)
    assert relative_normal_loss(g.depth_to_normals(3.1 * pseudo, K), n_pseudo, pairs) < 1e-12


def test_positive_when_the_prediction_misses_the_crease_and_blind_to_a_common_tilt():
    pairs = edge_guided_pairs(_crease_image(), 100, generator=torch.Generator().manual_seed(0))
    n_roof = g.depth_to_normals(roof(), K)
    flat = torch.full((1, 1, H, W), 4.0, dtype=torch.float64)
    assert relative_normal_loss(g.depth_to_normals(flat, K), n_roof, pairs) > 0.05
    # relative normals only: a single plane matches any other single plane
    assert relative_normal_loss(g.depth_to_normals(flat, K), g.depth_to_normals(tilted(), K), pairs) < 1e-12


def test_value_on_hand_made_pairs_and_invalid_pixels_are_dropped():
    n = torch.zeros(1, 3, 1, 3, dtype=torch.float64)
    n[0, 2] = -1.0  # all facing the camera
    n_star = n.clone()
    n_star[0, :, 0, 2] = torch.tensor([1.0, 0.0, 0.0])  # teacher: pixel 2 is perpendicular
    pairs = PointPairs(torch.tensor([[0, 0]]), torch.tensor([[1, 2]]))
    # pair (0,1): dots 1 vs 1 -> 0; pair (0,2): dots 1 vs 0 -> 1; mean 0.5
    torch.testing.assert_close(relative_normal_loss(n, n_star, pairs), torch.tensor(0.5, dtype=torch.float64))
    valid = torch.tensor([[[[True, True, False]]]])
    assert relative_normal_loss(n, n_star, pairs, valid) == 0
    pairs.valid = torch.tensor([[False, True]])
    torch.testing.assert_close(relative_normal_loss(n, n_star, pairs), torch.tensor(1.0, dtype=torch.float64))


def test_gradcheck_through_depth_to_normals():
    h, w = 5, 6
    Ks = torch.tensor([[6.0, 0.0, 2.3], [0.0, 5.0, 2.1], [0.0, 0.0, 1.0]], dtype=torch.float64)[None]
    gen = torch.Generator().manual_seed(1)
    pseudo_n = g.depth_to_normals(torch.rand(1, 1, h, w, generator=gen, dtype=torch.float64) + 2, Ks)
    depth = (torch.rand(1, 1, h, w, generator=gen, dtype=torch.float64) + 2).requires_grad_()
    idx = torch.randint(0, h * w, (2, 1, 40), generator=gen)
    pairs = PointPairs(idx[0], idx[1])
    fn = lambda d: relative_normal_loss(g.depth_to_normals(d, Ks), pseudo_n, pairs)  # noqa: E731
    assert torch.autograd.gradcheck(fn, (depth,))
