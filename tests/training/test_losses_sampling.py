"""Pair sampling: dynamic-focused (DRR), random, edge-guided (ERN); index sets and reproducibility."""

import math

import pytest
import torch

from training.losses.sampling import (
    PointPairs,
    dynamic_count,
    dynamic_focused_pairs,
    edge_guided_pairs,
    gather_pixels,
    image_edges,
    random_pairs,
)

H, W = 20, 30


def _mask_with_dynamic_blob(seed=0):
    gen = torch.Generator().manual_seed(seed)
    mask = 0.9 + 0.1 * torch.rand(2, 1, H, W, generator=gen)
    mask[0, 0, 5:12, 3:12] = 0.3 * torch.rand(7, 9, generator=gen)  # a moving object: 63 px
    mask[1, 0, 10:18, 20:28] = 0.2
    return mask


def test_dynamic_pairs_start_in_the_lowest_20_percent_and_end_in_the_static_rest():
    mask = _mask_with_dynamic_blob()
    gen = torch.Generator().manual_seed(1)
    pairs = dynamic_focused_pairs(mask, 0.2, generator=gen)
    k = dynamic_count(H * W, 0.2)
    assert k == 120 and pairs.idx0.shape == pairs.idx1.shape == (2, k)
    flat = mask.reshape(2, -1)
    for b in range(2):
        threshold = flat[b].sort().values[k - 1]
        dynamic = set(torch.nonzero(flat[b] <= threshold).flatten().tolist())
        assert len(dynamic) == k  # no ties at the threshold in this mask
        assert set(pairs.idx0[b].tolist()) == dynamic  # every dynamic pixel once
        assert not (set(pairs.idx1[b].tolist()) & dynamic)  # partners from the static remainder
    # the moving object is inside the dynamic set
    blob = {r * W + c for r in range(5, 12) for c in range(3, 12)}
    assert blob <= set(pairs.idx0[0].tolist())
    # a fixed number of dynamic pairs draws from the same set
    some = dynamic_focused_pairs(mask, 0.2, num_pairs=500, generator=gen)
    assert some.idx0.shape == (2, 500)
    assert set(some.idx0[0].tolist()) <= set(pairs.idx0[0].tolist())


def test_sampling_is_reproducible_from_the_generator_and_random_ablation_differs():
    mask = _mask_with_dynamic_blob()
    a = dynamic_focused_pairs(mask, generator=torch.Generator().manual_seed(5))
    b = dynamic_focused_pairs(mask, generator=torch.Generator().manual_seed(5))
    c = dynamic_focused_pairs(mask, generator=torch.Generator().manual_seed(6))
    assert torch.equal(a.idx0, b.idx0) and torch.equal(a.idx1, b.idx1) and not torch.equal(a.idx1, c.idx1)
    r = random_pairs(2, H * W, a.idx0.shape[1], torch.Generator().manual_seed(5))
    assert r.idx0.shape == a.idx0.shape and r.idx0.max() < H * W and r.idx0.min() >= 0
    dynamic = set(a.idx0[0].tolist())
    share_dynamic = sum(i in dynamic for i in r.idx0[0].tolist()) / r.idx0.shape[1]
    assert share_dynamic < 0.5  # uniform first points: ~20 % land in the dynamic set, not 100 %
    with pytest.raises(ValueError, match="dynamic_ratio"):
        dynamic_count(100, 1.0)


def test_gather_pixels_and_pair_concatenation():
    x = torch.arange(2 * 3 * 4 * 5, dtype=torch.float32).reshape(2, 3, 4, 5)
    idx = torch.tensor([[0, 7, 19], [3, 3, 12]])
    got = gather_pixels(x, idx)
    assert got.shape == (2, 3, 3)
    assert got[1, 2].tolist() == [x[1, 2, 0, 3].item(), x[1, 2, 0, 3].item(), x[1, 2, 2, 2].item()]
    p = PointPairs(idx, idx).cat(PointPairs(idx, idx, torch.zeros_like(idx, dtype=torch.bool)))
    assert p.idx0.shape == (2, 6) and p.valid[:, :3].all() and not p.valid[:, 3:].any()


def _step_image(angle_deg, offset=0.0):
    """Dark/bright halves split by a line through the centre whose normal points at angle_deg."""
    v, u = torch.meshgrid(torch.arange(40.0), torch.arange(48.0), indexing="ij")
    a = math.radians(angle_deg)
    s = (u - 23.7) * math.cos(a) + (v - 19.6) * math.sin(a) - offset
    return (s > 0).float().expand(3, -1, -1)[None].clone(), s


@pytest.mark.parametrize("angle", [0.0, 90.0, 45.0, -45.0, 135.0])
def test_edge_guided_pairs_sit_on_the_edge_and_straddle_it(angle):
    img, s = _step_image(angle)
    gen = torch.Generator().manual_seed(0)
    pairs = edge_guided_pairs(img, num_anchors=200, min_distance=3, max_distance=8, generator=gen)
    n = 200
    assert pairs.idx0.shape == (1, 3 * n) and pairs.valid.all()
    side = (s.flatten() > 0)
    dist = s.flatten().abs()
    a, b = pairs.idx0[0, :n], pairs.idx1[0, :n]  # (a, b): both on the negative side
    b2, c = pairs.idx0[0, n : 2 * n], pairs.idx1[0, n : 2 * n]  # (b, c): across the edge
    c2, d = pairs.idx0[0, 2 * n :], pairs.idx1[0, 2 * n :]  # (c, d): both on the positive side
    assert torch.equal(b, b2) and torch.equal(c, c2)  # neighbours share points
    assert (side[b] != side[c]).all()  # the middle pair straddles the edge, for every orientation
    assert (~side[a]).all() and (~side[b]).all() and side[c].all() and side[d].all()
    assert (dist[a] >= dist[b] - 0.75).all() and (dist[d] >= dist[c] - 0.75).all()  # far, near | near, far
    # a short random distance (3..8 px, from an anchor within ~1.5 px of the edge, rounded to pixels)
    assert dist[b].min() > 0.5 and dist[b].max() < 8 + 2.3 and dist[d].max() < 8 + 2.3


def test_edge_anchors_follow_strong_gradients_and_flat_images_are_marked_invalid():
    img, s = _step_image(0.0)
    mag, grad = image_edges(img)
    assert mag.shape == (1, 1, 40, 48) and grad.shape == (1, 2, 40, 48)
    strong = mag[0, 0] >= 0.1 * mag.max()
    assert (s[strong].abs() < 1.5).all()  # only pixels next to the edge count as edges
    torch.testing.assert_close(grad[0, :, 20, 23], torch.tensor([0.5, 0.0]))  # d/du > 0: dark to bright
    img_v, _ = _step_image(90.0)  # bright below: d/dv > 0 (v grows downwards)
    assert image_edges(img_v)[1][0, 1, 20, 24] > 0 and image_edges(img_v)[1][0, 0, 20, 24] == 0
    flat = torch.full((2, 3, 10, 10), 0.5)
    flat[1, :, :, 5:] = 1.0
    pairs = edge_guided_pairs(flat, num_anchors=10, generator=torch.Generator().manual_seed(0))
    assert not pairs.valid[0].any() and pairs.valid[1].all()
    with pytest.raises(ValueError, match="distance"):
        edge_guided_pairs(flat, min_distance=5, max_distance=2)


def test_edge_guided_pairs_reproducible():
    img, _ = _step_image(30.0)
    a = edge_guided_pairs(img, 50, generator=torch.Generator().manual_seed(3))
    b = edge_guided_pairs(img, 50, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a.idx0, b.idx0) and torch.equal(a.idx1, b.idx1)
