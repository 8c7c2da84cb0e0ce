"""Auto-masking and per-pixel minimum reprojection on hand-made error maps."""

import pytest
import torch

from training.losses.automask import auto_mask
from training.losses.min_reprojection import min_reprojection


def test_auto_mask_is_strict():
    warped = torch.tensor([0.0, 0.1, 0.2, 0.3])
    identity = torch.tensor([0.0, 0.2, 0.2, 0.1])
    # identical frames (0 vs 0) and ties are ignored; only a real improvement is kept
    assert auto_mask(warped, identity).tolist() == [False, True, False, False]
    with pytest.raises(ValueError, match="match"):
        auto_mask(warped, identity[:3])


def test_min_reprojection_picks_the_better_reference_per_pixel():
    # two references, 1 x 4 pixels; reference 0 is better on the left, 1 on the right
    errors = torch.tensor([[0.1, 0.2, 0.9, 0.8], [0.5, 0.6, 0.3, 0.1]]).view(2, 1, 1, 1, 4)
    candidate = torch.ones_like(errors, dtype=torch.bool)
    sel = min_reprojection(errors, candidate)
    assert sel.index.flatten().tolist() == [0, 0, 1, 1]
    torch.testing.assert_close(sel.take(errors).flatten(), torch.tensor([0.1, 0.2, 0.3, 0.1]))
    # a second map is picked by the same choice (the geometry term follows the photometric one)
    other = torch.arange(8.0).view(2, 1, 1, 1, 4)
    assert sel.take(other).flatten().tolist() == [0.0, 1.0, 6.0, 7.0]


def test_min_reprojection_skips_references_a_pixel_does_not_project_into():
    errors = torch.tensor([[0.1, 0.1, 0.1], [0.5, 0.5, 0.5]]).view(2, 1, 1, 1, 3)
    candidate = torch.tensor([[True, False, False], [True, True, False]]).view(2, 1, 1, 1, 3)
    sel = min_reprojection(errors, candidate)
    assert sel.index.flatten().tolist() == [0, 1, 0]
    assert sel.valid.flatten().tolist() == [True, True, False]


def test_min_reprojection_shape_check():
    with pytest.raises(ValueError, match="R, B, 1, H, W"):
        min_reprojection(torch.zeros(2, 1, 4, 4), torch.ones(2, 1, 4, 4, dtype=torch.bool))
