"""Correspondences keyframe -> current frame from dense optical flow (OpenCV DIS).

The flow is computed between consecutive frames (small motion, where DIS is reliable) in both
directions; a pixel whose forward flow is not undone by the backward flow (forward-backward
disagreement > ``fb_threshold_px``) is rejected. ``FlowChain`` composes the per-step flows into the
flow from the keyframe to the current frame, F_kc(x) = F_kp(x) + F_pc(x + F_kp(x)), and carries
validity along (a pixel rejected once stays rejected). Matches are keyframe pixels on a regular grid
(well spread by construction), with valid depth, not masked, flow valid; ``refine_klt`` then
re-tracks them from the keyframe image with KLT started at the chained position (sub-pixel, no
accumulated drift).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vo.mono.config import FlowConfig

_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}


def to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) RGB uint8 or float [0, 1] (or (H, W)) -> (H, W) uint8 gray."""
    a = np.asarray(image)
    if a.dtype != np.uint8:
        a = np.clip(a * 255.0 + 0.5, 0, 255).astype(np.uint8)
    if a.ndim == 3:
        a = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(a)


def _grid(h: int, w: int) -> np.ndarray:
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return np.stack([u, v], -1)


def warp_by_flow(field: np.ndarray, flow: np.ndarray, interpolation=cv2.INTER_LINEAR) -> np.ndarray:
    """field(x + flow(x)) for every pixel x (bilinear; outside the image: 0)."""
    h, w = flow.shape[:2]
    maps = _grid(h, w) + flow
    return cv2.remap(field, maps[..., 0], maps[..., 1], interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def inside(flow: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Pixels whose flow lands inside the image (``margin`` px from the border)."""
    h, w = flow.shape[:2]
    p = _grid(h, w) + flow
    return (p[..., 0] >= margin) & (p[..., 0] <= w - 1 - margin) & (p[..., 1] >= margin) & (p[..., 1] <= h - 1 - margin)


def forward_backward_valid(fwd: np.ndarray, bwd: np.ndarray, threshold_px: float) -> np.ndarray:
    """|fwd(x) + bwd(x + fwd(x))| < threshold, and x + fwd(x) inside the image."""
    back = warp_by_flow(bwd, fwd)
    err = np.linalg.norm(fwd + back, axis=-1)
    return (err < threshold_px) & inside(fwd)


def _inverse_approx(fwd: np.ndarray) -> np.ndarray:
    """An approximation of the flow b -> a, negated: the forward flow sampled where b's pixels came
    from (one fixed-point step y - F(y - F(y)))."""
    return warp_by_flow(fwd, -warp_by_flow(fwd, -fwd))


def compose_flow(f_ab: np.ndarray, f_bc: np.ndarray) -> np.ndarray:
    """F_ac(x) = F_ab(x) + F_bc(x + F_ab(x))."""
    return f_ab + warp_by_flow(f_bc, f_ab)


class DenseFlow:
    """DIS optical flow, forward and backward, with the forward-backward check."""

    def __init__(self, cfg: FlowConfig):
        self.cfg = cfg
        self._dis = cv2.DISOpticalFlow_create(_PRESETS[cfg.preset])

    def flow(self, gray_a: np.ndarray, gray_b: np.ndarray, init: np.ndarray | None = None) -> np.ndarray:
        """(H, W, 2) float32: pixel x of a is at x + flow(x) in b. ``init``: an approximation DIS
        starts from (OpenCV's DIS refines a flow passed to ``calc``), for motions too large for its
        pyramid alone."""
        return self._dis.calc(gray_a, gray_b, None if init is None else np.array(init, np.float32, copy=True))

    def flow_checked(self, gray_a: np.ndarray, gray_b: np.ndarray, init: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(forward flow a -> b, valid mask) with the forward-backward check; ``init`` the forward
        flow's approximation (the backward one starts from the forward flow at its landing point, negated)."""
        fwd = self.flow(gray_a, gray_b, init)
        bwd = self.flow(gray_b, gray_a, None if init is None else -_inverse_approx(fwd))
        return fwd, forward_backward_valid(fwd, bwd, self.cfg.fb_threshold_px)


class FlowChain:
    """Flow from the keyframe to the latest frame, composed from consecutive-frame flows."""

    def __init__(self, cfg: FlowConfig):
        self.cfg = cfg
        self.dense = DenseFlow(cfg)
        self.kf_gray: np.ndarray | None = None
        self.prev_gray: np.ndarray | None = None
        self.flow_kc: np.ndarray | None = None
        self.valid_kc: np.ndarray | None = None

    def reset(self, image: np.ndarray) -> None:
        """A new keyframe (``image``): the chain restarts at zero flow."""
        g = to_gray(image)
        self.kf_gray = self.prev_gray = g
        self.flow_kc = np.zeros(g.shape + (2,), np.float32)
        self.valid_kc = np.ones(g.shape, bool)

    def peek(self, image: np.ndarray, init: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(flow keyframe -> image, valid, gray image) without advancing the chain. ``init``: an
        approximation of the step's flow (previous frame -> image) for DIS to start from."""
        if self.kf_gray is None:
            raise RuntimeError("FlowChain.peek before reset (no keyframe)")
        g = to_gray(image)
        if g.shape != self.prev_gray.shape:
            raise ValueError(f"frame size {g.shape[::-1]} differs from the keyframe's {self.prev_gray.shape[::-1]}")
        f_pc, ok_pc = self.dense.flow_checked(self.prev_gray, g, init)
        flow = compose_flow(self.flow_kc, f_pc)
        # validity carried along the chain: valid at x in kf and valid at the point it reached in prev
        ok_at = warp_by_flow(ok_pc.astype(np.float32), self.flow_kc) > 0.999
        valid = self.valid_kc & ok_at & inside(flow)
        return flow, valid, g

    def commit(self, flow: np.ndarray, valid: np.ndarray, gray: np.ndarray) -> None:
        self.flow_kc, self.valid_kc, self.prev_gray = flow, valid, gray


@dataclass
class Matches:
    pts_kf: np.ndarray  # (N, 2) float64 keyframe pixels (u, v)
    pts_cur: np.ndarray  # (N, 2) float64 their positions in the current frame
    depth_kf: np.ndarray  # (N,) keyframe depth there (0 where unknown)

    def __len__(self) -> int:
        return len(self.pts_kf)

    def subset(self, keep: np.ndarray) -> "Matches":
        return Matches(self.pts_kf[keep], self.pts_cur[keep], self.depth_kf[keep])


def sample_matches(
    flow: np.ndarray,
    valid: np.ndarray,
    depth_kf: np.ndarray | None,
    cfg: FlowConfig,
    exclude: np.ndarray | None = None,
) -> Matches:
    """Grid keyframe pixels with valid flow (and depth when given), not excluded."""
    h, w = valid.shape
    b, s = cfg.border_px, cfg.grid_step_px
    vv, uu = np.meshgrid(np.arange(b, h - b, s), np.arange(b, w - b, s), indexing="ij")
    vv, uu = vv.ravel(), uu.ravel()
    ok = valid[vv, uu]
    if exclude is not None:
        ok &= ~np.asarray(exclude, bool)[vv, uu]
    d = np.zeros(len(vv), np.float64) if depth_kf is None else np.asarray(depth_kf, np.float64)[vv, uu]
    if depth_kf is not None:
        ok &= np.isfinite(d) & (d > 0)
    idx = np.flatnonzero(ok)
    if len(idx) > cfg.max_matches:  # a regular subsample keeps the spread
        idx = idx[np.linspace(0, len(idx) - 1, cfg.max_matches).astype(np.int64)]
    uu, vv = uu[idx], vv[idx]
    f = flow[vv, uu].astype(np.float64)
    pts_kf = np.stack([uu, vv], 1).astype(np.float64)
    return Matches(pts_kf, pts_kf + f, d[idx])


def klt_from_guess(
    gray_a: np.ndarray, gray_b: np.ndarray, pts_a: np.ndarray, guess_b: np.ndarray,
    window_px: int, levels: int, max_shift_px: float, border_px: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(positions in b, ok): KLT of ``pts_a`` (N, 2) from image a to b, started at ``guess_b``; not
    ok where KLT failed, moved a point farther than ``max_shift_px`` from its guess (0: no such
    check), or left the image (``border_px`` from its edge). OpenCV writes its result into the
    array of starting positions: it is given a copy of the guess, so the shift is measured."""
    p0 = np.ascontiguousarray(pts_a, np.float32)
    p1 = np.ascontiguousarray(guess_b, np.float32)  # not modified: OpenCV gets a copy
    if len(p0) == 0:
        return p1.astype(np.float64), np.zeros(0, bool)
    w = int(window_px)
    p1r, st, _ = cv2.calcOpticalFlowPyrLK(
        gray_a, gray_b, p0, p1.copy(), winSize=(w, w), maxLevel=int(levels),
        flags=cv2.OPTFLOW_USE_INITIAL_FLOW, criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 10, 0.01),
    )
    h, wd = gray_b.shape
    b = float(border_px)
    ok = (st.ravel() > 0) & np.all(np.isfinite(p1r), 1)
    if max_shift_px > 0:
        ok &= np.linalg.norm(p1r - p1, axis=1) <= max_shift_px
    ok &= (p1r[:, 0] >= b) & (p1r[:, 0] <= wd - 1 - b) & (p1r[:, 1] >= b) & (p1r[:, 1] <= h - 1 - b)
    return p1r.astype(np.float64), ok


def refine_klt(kf_gray: np.ndarray, cur_gray: np.ndarray, m: Matches, cfg: FlowConfig) -> Matches:
    """KLT from the keyframe image, started at the flow's positions; failures (and, with
    ``klt_max_shift_px`` > 0, matches KLT moved farther than that) are dropped."""
    if len(m) == 0:
        return m
    p1r, ok = klt_from_guess(kf_gray, cur_gray, m.pts_kf, m.pts_cur, cfg.klt_window_px, cfg.klt_levels, cfg.klt_max_shift_px)
    out = m.subset(ok)
    out.pts_cur = p1r[ok]
    return out
