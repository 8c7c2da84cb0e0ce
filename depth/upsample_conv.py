"""One decoder level's "nearest 2x upsampling, concatenation with the skip, reflect-padded conv3x3"
computed without the upsampled map: a stride-2 transposed convolution of the low-resolution map
(4x4 kernel built from the 3x3 one, replicate padding) plus the 3x3 convolution of the skip alone.
The same function (to float rounding) with ~22 % fewer multiply-adds in the decoder, and its
backward never touches an upsampled map or a concatenation either.

Why it is exact: after nearest upsampling u[2r + a] = y[r], so the three rows a 3x3 kernel (rows
W0, W1, W2) reads around output row 2r + a are (y[r-1], y[r], y[r]) for a = 0 and (y[r], y[r],
y[r+1]) for a = 1: per output phase a 2x2 kernel on y with rows [W0, W1 + W2] or [W0 + W1, W2],
likewise for columns, which is a transposed convolution with stride 2 and the 4x4 kernel whose rows
are [W2, W1 + W2, W0 + W1, W0]. The reflection padding of u by one pixel reads u[-1] = u[1] = y[0]
and u[2H] = u[2H-2] = y[H-1]: replicate padding of y.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

# which rows of the 3x3 kernel add into each row of the equivalent 4x4 transposed-conv kernel
ROWS = torch.tensor([[0.0, 0.0, 1.0], [0.0, 1.0, 1.0], [1.0, 1.0, 0.0], [1.0, 0.0, 0.0]])


def deconv_weight(w_up: torch.Tensor) -> torch.Tensor:
    """(C_out, C_up, 3, 3) conv weight of the upsampled channels -> (C_up, C_out, 4, 4) weight of the
    stride-2 transposed convolution of the low-resolution map (differentiable in ``w_up``)."""
    rows = ROWS.to(w_up)
    return torch.einsum("kp,ocpq,lq->cokl", rows, w_up, rows)


def upsample_concat_conv(y: torch.Tensor, skip: torch.Tensor | None, weight: torch.Tensor,
                         bias: torch.Tensor | None) -> torch.Tensor:
    """``conv3x3_reflect(cat(upsample2_nearest(y), skip), weight, bias)`` without the upsampled map
    (module docstring); ``weight`` (C_out, C_up + C_skip, 3, 3)."""
    c_up = y.shape[1]
    # padding=3 on the replicate-padded input: output row o = 2 i' - 3 + k lands on 2r + a
    out = F.conv_transpose2d(F.pad(y, (1, 1, 1, 1), mode="replicate"), deconv_weight(weight[:, :c_up]), bias,
                             stride=2, padding=3)
    if skip is not None:
        out = out + F.conv2d(F.pad(skip, (1, 1, 1, 1), mode="reflect"), weight[:, c_up:])
    return out
