"""Confident depth ranking loss (SC-DepthV3 DRR) and the older ranking loss it replaces.

For a point pair with predicted depths (p0, p1) and pseudo-depths (p0*, p1*) the teacher's label is
    l = +1 if p0*/p1* >= 1 + tau   (the teacher says point 0 is FARTHER),
    l = -1 if p0*/p1* <= 1/(1 + tau) (point 0 is nearer),
    l =  0 otherwise (too close to call).
Confident loss (tau = 0.15): phi = log(1 + exp(-l (p0 - p1))) averaged over the pairs with l != 0;
pairs with l = 0 are dropped. Minimising it pushes p0 > p1 when l = +1, i.e. a teacher-farther point
farther. The old loss (tau = 0.03) also adds (p0 - p1)^2 for the l = 0 pairs and averages over all
pairs. p is the predicted *depth* in network units, as in the paper and its released code (not log
depth), so the margin scales with the depth; pseudo-depths enter only through their ratio, so the
teacher's unknown scale does not matter.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

CONFIDENT_TAU = 0.15
OLD_TAU = 0.03


def ranking_labels(pseudo0: torch.Tensor, pseudo1: torch.Tensor, tau: float) -> torch.Tensor:
    """Teacher ordinal labels in {-1, 0, +1} (the dtype of the inputs); +1 means point 0 is farther."""
    if tau <= 0:
        raise ValueError(f"ranking tau must be > 0, got {tau}")
    # p0*/p1* >= 1+tau written without a division (pseudo-depths are > 0 where valid)
    farther = pseudo0 >= (1 + tau) * pseudo1
    nearer = pseudo0 * (1 + tau) <= pseudo1
    return farther.to(pseudo0.dtype) - nearer.to(pseudo0.dtype)


def _pair_valid(pseudo0, pseudo1, valid):
    ok = torch.isfinite(pseudo0) & torch.isfinite(pseudo1) & (pseudo0 > 0) & (pseudo1 > 0)
    return ok if valid is None else ok & valid


def confident_ranking_loss(
    pred0: torch.Tensor,
    pred1: torch.Tensor,
    pseudo0: torch.Tensor,
    pseudo1: torch.Tensor,
    tau: float = CONFIDENT_TAU,
    valid: torch.Tensor | None = None,
) -> torch.Tensor:
    """Mean of log(1 + exp(-l (p0 - p1))) over valid pairs with l != 0 (0 if there is none).

    All inputs have one shape (any, e.g. (B, N)); ``valid`` (bool) drops pairs, as do non-positive
    pseudo-depths.
    """
    label = ranking_labels(pseudo0, pseudo1, tau)
    use = _pair_valid(pseudo0, pseudo1, valid) & (label != 0)
    phi = F.softplus(-label * (pred0 - pred1))  # = log(1 + exp(.)), without overflow
    phi = torch.where(use, phi, 0.0)
    return phi.sum() / use.sum().clamp(min=1).to(phi.dtype)


def old_ranking_loss(
    pred0: torch.Tensor,
    pred1: torch.Tensor,
    pseudo0: torch.Tensor,
    pseudo1: torch.Tensor,
    tau: float = OLD_TAU,
    valid: torch.Tensor | None = None,
) -> torch.Tensor:
    """The ranking loss V3 replaced: log-loss on l != 0 pairs plus (p0 - p1)^2 on l = 0 pairs, mean over
    all valid pairs."""
    label = ranking_labels(pseudo0, pseudo1, tau)
    use = _pair_valid(pseudo0, pseudo1, valid)
    diff = pred0 - pred1
    phi = torch.where(label != 0, F.softplus(-label * diff), diff * diff)
    phi = torch.where(use, phi, 0.0)
    return phi.sum() / use.sum().clamp(min=1).to(phi.dtype)
