"""Moving objects from flow: keyframe pixels whose flow disagrees with the rigid flow.

With keyframe depth D and the frame's pose T_cur_kf, a static keyframe pixel x must appear at
pi(K T_cur_kf D(x) K^-1 x) (the rigid flow). Where the measured flow lands elsewhere by more than
``abs_px + rel * |rigid flow|`` (network depth is wrong by some percent, which bends the rigid flow
in proportion to its length), and by more than ``relative_factor`` times the frame's median of
that normalised disagreement (a poor depth map makes every pixel disagree a little), the pixel
moved by itself. The candidates are cleaned like the
depth-consistency mask (``vo.dynamic_mask.clean_mask``: opening, small components dropped,
dilation) and carried into the current frame along the flow.
"""

from __future__ import annotations

import cv2
import numpy as np

from vo.dynamic_mask import _ellipse, clean_mask  # noqa: F401 (clean_mask re-exported for vo.mono.tracker)
from vo.mono.config import FlowMaskConfig


def rigid_flow(depth_kf: np.ndarray, T_cur_kf: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """((H, W, 2) flow a static scene would have, valid) for keyframe depth and pose."""
    h, w = depth_kf.shape
    K = np.asarray(K, np.float64)
    T = np.asarray(T_cur_kf, np.float64)
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    d = np.asarray(depth_kf, np.float64)
    x = (u - K[0, 2]) / K[0, 0] * d
    y = (v - K[1, 2]) / K[1, 1] * d
    R, t = T[:3, :3], T[:3, 3]
    X = R[0, 0] * x + R[0, 1] * y + R[0, 2] * d + t[0]
    Y = R[1, 0] * x + R[1, 1] * y + R[1, 2] * d + t[1]
    Z = R[2, 0] * x + R[2, 1] * y + R[2, 2] * d + t[2]
    valid = np.isfinite(d) & (d > 0) & (Z > 1e-6)
    Zs = np.where(valid, Z, 1.0)
    fu = K[0, 0] * X / Zs + K[0, 2] - u
    fv = K[1, 1] * Y / Zs + K[1, 2] - v
    flow = np.stack([fu, fv], -1).astype(np.float32)
    flow[~valid] = 0
    return flow, valid


def flow_disagreement(
    flow: np.ndarray, valid: np.ndarray, depth_kf: np.ndarray, T_cur_kf: np.ndarray, K: np.ndarray, cfg: FlowMaskConfig
) -> tuple[np.ndarray, np.ndarray]:
    """(raw mover candidates, pixels that disagree at all: r > 1 without the relative test), keyframe pixels."""
    rf, ok = rigid_flow(depth_kf, T_cur_kf, K)
    err = np.linalg.norm(flow - rf, axis=-1)
    mag = np.linalg.norm(rf, axis=-1)
    r = err / (cfg.abs_px + cfg.rel * mag)  # > 1: disagrees beyond what depth error explains
    use = valid & ok
    disagree = use & (r > 1.0)
    out = disagree
    if cfg.relative_factor > 0 and use.any():
        # where the whole depth map is poor, static pixels disagree everywhere: only pixels far
        # worse than the frame's typical disagreement are movers
        out = disagree & (r > cfg.relative_factor * float(np.median(r[use])))
    return out, disagree


def flow_mover_mask(flow, valid, depth_kf, T_cur_kf, K, cfg: FlowMaskConfig) -> np.ndarray:
    """Cleaned mover mask in keyframe pixels."""
    return clean_mask(flow_disagreement(flow, valid, depth_kf, T_cur_kf, K, cfg)[0], cfg)


def carry_mask(mask_kf: np.ndarray, flow: np.ndarray, close_px: int = 5) -> np.ndarray:
    """A keyframe-pixel mask moved along the flow into the current frame (splat + closing)."""
    h, w = mask_kf.shape
    vv, uu = np.nonzero(mask_kf)
    out = np.zeros((h, w), np.uint8)
    if len(uu):
        f = flow[vv, uu]
        u = np.rint(uu + f[:, 0]).astype(np.int64)
        v = np.rint(vv + f[:, 1]).astype(np.int64)
        ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        out[v[ok], u[ok]] = 1
    return cv2.morphologyEx(out, cv2.MORPH_CLOSE, _ellipse(close_px)).astype(bool)
