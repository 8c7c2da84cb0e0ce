"""Keyframes: when a frame becomes one (motion / overlap / inliers), and what is kept of each.

Decision (``keyframe_reason``): the current frame becomes the next keyframe when its motion from
the keyframe is large (translation relative to the keyframe's median depth, so the same setting
works for metres and for network depth units; rotation in degrees), when the keyframe's points
no longer cover it (the aligner's ``valid_ratio``), when alignment inliers drop (a mover or
texture-poor view took over), or after ``max_frames`` frames.

Storage (``KeyframeStore``) is bounded so memory stays flat over long sequences: the last few
keyframes are kept in full (image, depth, the aligner's prepared reference) for covisibility
edges; of the others only small records stay in memory (pose-graph id, frame index, median depth,
the moving-object mask as packed bits) and their image and sensor depth are re-read from the
sequence when needed (loop-closure verification, final re-fusion). Network depth cannot be
re-read, so in monocular mode each keyframe keeps its depth as float16 (W x H x 2 bytes).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from vo.config import KeyframeConfig


def keyframe_reason(
    T_kf_cur: np.ndarray,
    valid_ratio: float | None,
    inlier_ratio: float | None,
    frames_since_keyframe: int,
    median_depth: float,
    cfg: KeyframeConfig,
) -> str | None:
    """Why the current frame should become a keyframe ("translation", "rotation", "overlap",
    "inliers", "max_frames"), or None. ``valid_ratio``/``inlier_ratio``: the frame's alignment
    against the keyframe (None when there was no alignment)."""
    if frames_since_keyframe < cfg.min_frames:
        return None
    T = np.asarray(T_kf_cur, dtype=np.float64)
    if np.linalg.norm(T[:3, 3]) > cfg.max_translation_ratio * median_depth:
        return "translation"
    cos = np.clip((np.trace(T[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
    if np.degrees(np.arccos(cos)) > cfg.max_rotation_deg:
        return "rotation"
    if valid_ratio is not None and valid_ratio < cfg.min_valid_ratio:
        return "overlap"
    if inlier_ratio is not None and inlier_ratio < cfg.min_inlier_ratio:
        return "inliers"
    if cfg.max_frames and frames_since_keyframe >= cfg.max_frames:
        return "max_frames"
    return None


def median_valid_depth(depth: np.ndarray) -> float:
    """Median of the positive finite depths (1.0 when there are none, a neutral unit)."""
    d = np.asarray(depth)
    valid = d[np.isfinite(d) & (d > 0)]
    return float(np.median(valid)) if valid.size else 1.0


@dataclass
class Keyframe:
    """The small per-keyframe record that stays in memory for the whole run."""

    kf_id: int  # pose-graph id (0, 1, 2, ... in creation order)
    frame_index: int  # index of its frame in the sequence
    timestamp: float
    median_depth: float  # depth units of its own depth (metres, or network units)
    reason: str  # why it became a keyframe ("first", "translation", ..., "lost")
    mask_bits: np.ndarray | None = None  # packed (H, W) bool: pixels left out of fusion (movers)
    shape: tuple[int, int] = (0, 0)  # (H, W)
    depth_f16: np.ndarray | None = None  # monocular mode only: network depth as float16

    def mask(self) -> np.ndarray | None:
        if self.mask_bits is None:
            return None
        h, w = self.shape
        return np.unpackbits(self.mask_bits, count=h * w).reshape(h, w).astype(bool)


@dataclass
class KeyframeData:
    """A keyframe in full: what covisibility alignment needs."""

    record: Keyframe
    image: np.ndarray
    depth: np.ndarray
    aligner: object  # an aligner with this keyframe set (vo.align DirectAligner / Open3DAligner)


def pack_mask(mask: np.ndarray | None) -> np.ndarray | None:
    if mask is None or not np.any(mask):
        return None
    return np.packbits(np.asarray(mask, dtype=bool).reshape(-1))


class KeyframeStore:
    """All keyframe records, the last ``keep_recent`` in full; others are re-read on demand."""

    def __init__(self, sequence, keep_recent: int, keep_depth: bool):
        self.sequence = sequence
        self.keep_recent = max(int(keep_recent), 1)
        self.keep_depth = bool(keep_depth)  # monocular: depth cannot be re-read
        self.records: dict[int, Keyframe] = {}
        self._recent: OrderedDict[int, KeyframeData] = OrderedDict()

    def __len__(self) -> int:
        return len(self.records)

    def __contains__(self, kf_id: int) -> bool:
        return kf_id in self.records

    def add(self, record: Keyframe, image: np.ndarray, depth: np.ndarray, aligner) -> None:
        if record.kf_id in self.records:
            raise ValueError(f"keyframe {record.kf_id} is already stored")
        if self.keep_depth:
            record.depth_f16 = np.asarray(depth, dtype=np.float16)
        self.records[record.kf_id] = record
        self._recent[record.kf_id] = KeyframeData(record, image, depth, aligner)
        while len(self._recent) > self.keep_recent:
            self._recent.popitem(last=False)

    @property
    def last(self) -> Keyframe | None:
        return self.records[next(reversed(self.records))] if self.records else None

    def recent(self, n: int, exclude: int | None = None) -> list[KeyframeData]:
        """Up to ``n`` most recent keyframes held in full, newest first (``exclude`` left out)."""
        out = [d for k, d in reversed(self._recent.items()) if k != exclude]
        return out[: max(int(n), 0)]

    def full(self, kf_id: int) -> KeyframeData | None:
        return self._recent.get(kf_id)

    def load(self, kf_id: int) -> tuple[np.ndarray, np.ndarray]:
        """(image, depth) of a keyframe: from memory when recent, else re-read from the sequence
        (monocular: the stored network depth)."""
        if kf_id in self._recent:
            d = self._recent[kf_id]
            return d.image, d.depth
        rec = self.records[kf_id]
        frame = self.sequence[rec.frame_index]
        if self.keep_depth:
            depth = rec.depth_f16.astype(np.float32)
        else:
            if frame.depth is None:
                raise ValueError(f"{frame.path}: keyframe {kf_id} has no depth when re-read")
            depth = frame.depth
        return frame.image, depth
