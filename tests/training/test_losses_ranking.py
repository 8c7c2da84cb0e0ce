"""Confident depth ranking loss and the old ranking loss: labels, sign, dropped and squared l = 0 pairs."""

import pytest
import torch
import torch.nn.functional as F

from training.losses.ranking import confident_ranking_loss, old_ranking_loss, ranking_labels


def test_labels_follow_tau_and_the_farther_convention():
    p0 = torch.tensor([2.0, 1.15, 1.14, 1.0, 1.0, 1.0])
    p1 = torch.tensor([1.0, 1.0, 1.0, 1.0, 1.15, 3.0])
    # +1: point 0 farther (ratio >= 1.15); -1: point 0 nearer (ratio <= 1/1.15); else 0
    assert ranking_labels(p0, p1, 0.15).tolist() == [1, 1, 0, 0, -1, -1]
    assert ranking_labels(p0, p1, 0.03).tolist() == [1, 1, 1, 0, -1, -1]
    # only ratios count: the teacher's unknown scale changes nothing
    assert torch.equal(ranking_labels(7 * p0, 7 * p1, 0.15), ranking_labels(p0, p1, 0.15))
    with pytest.raises(ValueError, match="tau"):
        ranking_labels(p0, p1, 0.0)


def test_gradient_pushes_a_teacher_farther_point_farther():
    pred = torch.tensor([1.0, 1.0], requires_grad=True)  # the prediction says "equal"
    loss = confident_ranking_loss(pred[:1], pred[1:], torch.tensor([3.0]), torch.tensor([1.0]))
    loss.backward()
    # gradient descent (pred -= lr * grad) raises p0 and lowers p1
    assert pred.grad[0] < 0 < pred.grad[1]
    # and a step of it does what it should
    with torch.no_grad():
        stepped = pred - 0.5 * pred.grad
    assert stepped[0] > stepped[1]
    # reversed teacher: reversed push
    pred.grad = None
    confident_ranking_loss(pred[:1], pred[1:], torch.tensor([1.0]), torch.tensor([3.0])).backward()
    assert pred.grad[0] > 0 > pred.grad[1]


def test_value_and_that_l0_pairs_are_dropped():
    p0, p1 = torch.tensor([2.0, 1.0, 5.0]), torch.tensor([1.0, 3.0, 4.0])
    s0, s1 = torch.tensor([4.0, 1.0, 1.0]), torch.tensor([1.0, 2.0, 1.05])  # labels +1, -1, 0
    expected = (F.softplus(torch.tensor(-1.0)) + F.softplus(torch.tensor(-2.0))) / 2
    torch.testing.assert_close(confident_ranking_loss(p0, p1, s0, s1), expected)
    # adding any number of l = 0 pairs changes nothing, whatever their predictions
    more = confident_ranking_loss(
        torch.cat([p0, torch.tensor([10.0, 0.1])]), torch.cat([p1, torch.tensor([0.2, 9.0])]),
        torch.cat([s0, torch.tensor([1.0, 2.0])]), torch.cat([s1, torch.tensor([1.0, 2.1])]),
    )
    torch.testing.assert_close(more, expected)
    # the l = 0 pair gets no gradient
    p0g = p0.clone().requires_grad_()
    confident_ranking_loss(p0g, p1, s0, s1).backward()
    assert p0g.grad[2] == 0 and p0g.grad[0] != 0


def test_old_loss_uses_tau_003_and_the_squared_term():
    p0, p1 = torch.tensor([2.0, 1.0, 5.0, 3.0]), torch.tensor([1.0, 3.0, 4.0, 3.0])
    s0, s1 = torch.tensor([4.0, 1.0, 1.05, 1.0]), torch.tensor([1.0, 2.0, 1.0, 1.01])
    # tau 0.03: the 1.05 ratio is now +1; the 1.01 pair is 0 and contributes (p0 - p1)^2 = 0
    expected = (F.softplus(torch.tensor(-1.0)) + F.softplus(torch.tensor(-2.0)) + F.softplus(torch.tensor(-1.0)) + 0.0) / 4
    torch.testing.assert_close(old_ranking_loss(p0, p1, s0, s1), expected)
    # an l = 0 pair with different predictions is pulled together (squared term)
    pred = torch.tensor([2.0, 1.0], requires_grad=True)
    loss = old_ranking_loss(pred[:1], pred[1:], torch.tensor([1.0]), torch.tensor([1.0]))
    torch.testing.assert_close(loss, torch.tensor(1.0))
    loss.backward()
    assert pred.grad[0] > 0 > pred.grad[1]
    # while the confident loss ignores that pair entirely
    assert confident_ranking_loss(pred[:1], pred[1:], torch.tensor([1.0]), torch.tensor([1.0])) == 0


def test_invalid_pseudo_depth_and_valid_mask_drop_pairs_and_no_pairs_give_zero():
    p0, p1 = torch.tensor([1.0, 1.0, 1.0]), torch.tensor([2.0, 2.0, 2.0])
    s0, s1 = torch.tensor([2.0, 0.0, float("nan")]), torch.tensor([1.0, 1.0, 1.0])
    only_first = confident_ranking_loss(p0[:1], p1[:1], s0[:1], s1[:1])
    torch.testing.assert_close(confident_ranking_loss(p0, p1, s0, s1), only_first)
    valid = torch.tensor([False, True, True])
    assert confident_ranking_loss(p0, p1, s0, s1, valid=valid) == 0
    # large margins stay finite (softplus, not log(1 + exp))
    big = confident_ranking_loss(torch.tensor([-100.0]), torch.tensor([100.0]), torch.tensor([2.0]), torch.tensor([1.0]))
    assert torch.isfinite(big) and torch.isclose(big, torch.tensor(200.0))


def test_gradcheck():
    gen = torch.Generator().manual_seed(0)
    p0 = (torch.rand(2, 8, generator=gen, dtype=torch.float64) * 3).requires_grad_()
    p1 = (torch.rand(2, 8, generator=gen, dtype=torch.float64) * 3).requires_grad_()
    s0 = torch.rand(2, 8, generator=gen, dtype=torch.float64) + 0.5
    s1 = torch.rand(2, 8, generator=gen, dtype=torch.float64) + 0.5
    assert torch.autograd.gradcheck(lambda a, b: confident_ranking_loss(a, b, s0, s1), (p0, p1))
    assert torch.autograd.gradcheck(lambda a, b: old_ranking_loss(a, b, s0, s1), (p0, p1))
