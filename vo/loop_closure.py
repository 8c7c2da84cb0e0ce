"""Loop-closure candidates: cosine similarity of global image descriptors over a keyframe database.

The descriptor normally comes from the depth network (pooled encoder features,
``DepthPredictor.descriptor``); ``thumbnail_descriptor`` is a network-free fallback so the VO can
close loops in ``--depth sensor`` mode without a checkpoint. Candidates are only proposals: the VO
loop verifies each with the frame aligner before it adds a loop factor to the pose graph.
"""

from __future__ import annotations

import dataclasses
from collections import deque

import cv2
import numpy as np


@dataclasses.dataclass
class LoopClosureConfig:
    min_gap_keyframes: int = 10  # never propose one of the last N keyframes (they are odometry's job)
    min_gap_seconds: float = 3.0  # ... nor one closer in time than this (when timestamps are given)
    similarity_threshold: float = 0.6  # cosine similarity a candidate must reach
    top_k: int = 3  # at most this many candidates per query
    min_candidate_separation: int = 5  # candidates at least this many keyframes apart (no near-duplicates)
    # A candidate must also be at least as similar to the query as the least similar of the query's
    # last ``neighbour_keyframes`` keyframes (ORB-SLAM's relative test: where every view looks alike
    # to the descriptor, as a street does to a weakly trained network, the absolute threshold
    # proposes old keyframes at every new one, each verified and rejected). 0: the absolute
    # threshold alone.
    neighbour_keyframes: int = 3
    # ORB-SLAM's temporal consistency: a candidate is verified only when each of the
    # ``consistent_queries`` keyframes queried before this one had a candidate within
    # ``consistency_window`` keyframe ids of it (a real revisit persists over consecutive
    # keyframes; a chance resemblance does not). 0: every candidate is verified. At 1: KITTI 07
    # 0-159 monocular 53-55 -> 34-35 verified candidates (none accepted either way), the loop
    # stage 21-22 -> 13-14 ms/frame; 7-Scenes RGB-D the same 2 loops accepted of 5 -> 3 verified
    # (at 2 one of them was lost). ATEs unchanged.
    consistent_queries: int = 1
    consistency_window: int = 2


class CandidateConsistency:
    """The temporal consistency test of ``LoopClosureConfig.consistent_queries``: call ``filter``
    once per queried keyframe, in order, with its candidates; it returns those to verify."""

    def __init__(self, cfg: LoopClosureConfig):
        if cfg.consistent_queries < 0 or cfg.consistency_window < 0:
            raise ValueError(f"consistent_queries and consistency_window must be >= 0, got {cfg.consistent_queries}, {cfg.consistency_window}")
        self.cfg = cfg
        self._history: deque[list[int]] = deque(maxlen=max(cfg.consistent_queries, 1))

    def filter(self, candidates: list[tuple[int, float]]) -> list[tuple[int, float]]:
        n, w = self.cfg.consistent_queries, self.cfg.consistency_window
        if n == 0:
            return list(candidates)
        full = len(self._history) == n
        passing = [c for c in candidates if full and all(any(abs(int(c[0]) - p) <= w for p in prev) for prev in self._history)]
        self._history.append([int(c[0]) for c in candidates])
        return passing


class LoopClosureDetector:
    """Keyframe descriptor database; ``query`` returns [(kf_id, similarity)] best first."""

    def __init__(self, cfg: LoopClosureConfig | None = None):
        self.cfg = cfg or LoopClosureConfig()
        if self.cfg.top_k < 1:
            raise ValueError(f"top_k must be >= 1, got {self.cfg.top_k}")
        if self.cfg.neighbour_keyframes < 0:
            raise ValueError(f"neighbour_keyframes must be >= 0 (0: off), got {self.cfg.neighbour_keyframes}")
        self._desc = np.zeros((0, 0), np.float32)  # (capacity, D), grown by doubling
        self._ids = np.zeros(0, np.int64)
        self._times = np.zeros(0, np.float64)
        self._index: dict[int, int] = {}  # kf_id -> row
        self._n = 0

    def __len__(self) -> int:
        return self._n

    @property
    def dim(self) -> int | None:
        return self._desc.shape[1] if self._n else None

    def _check(self, descriptor: np.ndarray, what: str) -> np.ndarray:
        d = np.asarray(descriptor, dtype=np.float32).reshape(-1)
        if d.ndim != 1 or d.size == 0 or not np.all(np.isfinite(d)):
            raise ValueError(f"{what}: descriptor must be a finite (D,) vector, got shape {np.shape(descriptor)}")
        if self._n and d.size != self._desc.shape[1]:
            raise ValueError(f"{what}: descriptor has {d.size} values, the database holds {self._desc.shape[1]}")
        norm = float(np.linalg.norm(d))
        if norm < 1e-12:
            raise ValueError(f"{what}: descriptor is all zeros")
        return d / norm  # cheap insurance: cosine similarity needs unit vectors

    def add(self, kf_id: int, descriptor: np.ndarray, timestamp: float | None = None) -> None:
        kf_id = int(kf_id)
        if kf_id in self._index:
            raise ValueError(f"keyframe {kf_id} is already in the loop-closure database")
        d = self._check(descriptor, f"keyframe {kf_id}")
        if self._n == self._desc.shape[0]:
            cap = max(64, 2 * self._n)
            grown = np.zeros((cap, d.size), np.float32)
            if self._n:
                grown[: self._n] = self._desc[: self._n]
            self._desc = grown
            self._ids = np.resize(self._ids, cap)
            self._times = np.resize(self._times, cap)
        self._desc[self._n] = d
        self._ids[self._n] = kf_id
        self._times[self._n] = np.nan if timestamp is None else float(timestamp)
        self._index[kf_id] = self._n
        self._n += 1

    def similarities(self, descriptor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(kf_ids (N,), cosine similarity (N,)) against every stored keyframe."""
        if not self._n:
            return np.zeros(0, np.int64), np.zeros(0, np.float32)
        d = self._check(descriptor, "query")
        return self._ids[: self._n].copy(), self._desc[: self._n] @ d

    def query(self, descriptor: np.ndarray, kf_id: int, timestamp: float | None = None) -> list[tuple[int, float]]:
        """Loop-closure candidates for keyframe ``kf_id`` (stored or not yet stored): the ``top_k``
        most similar keyframes above the threshold, excluding the last ``min_gap_keyframes`` before
        it (and those within ``min_gap_seconds``), at least ``min_candidate_separation`` apart."""
        c = self.cfg
        ids, sim = self.similarities(descriptor)
        if not len(ids):
            return []
        # "recent" is by insertion order: the query's own row, or the end when it is not stored
        row = self._index.get(int(kf_id), self._n)
        rows = np.arange(self._n)
        ok = rows < row - c.min_gap_keyframes
        if timestamp is not None and c.min_gap_seconds > 0:
            dt = float(timestamp) - self._times[: self._n]
            ok &= ~(np.abs(dt) < c.min_gap_seconds)  # NaN (no timestamp) passes
        threshold = c.similarity_threshold
        if c.neighbour_keyframes > 0 and row > 0:
            threshold = max(threshold, float(sim[max(0, row - c.neighbour_keyframes) : row].min()))
        ok &= sim >= threshold
        cand = np.flatnonzero(ok)
        if not len(cand):
            return []
        cand = cand[np.argsort(-sim[cand], kind="stable")]
        picked: list[int] = []
        for r in cand:  # greedy suppression over a handful of candidates, not over the database
            if all(abs(int(r) - p) >= c.min_candidate_separation for p in picked):
                picked.append(int(r))
                if len(picked) == c.top_k:
                    break
        return [(int(ids[r]), float(sim[r])) for r in picked]


def thumbnail_descriptor(
    image: np.ndarray,
    thumb_size: tuple[int, int] = (16, 12),
    hist_grid: int = 2,
    hist_bins: tuple[int, int] = (12, 4),
    hist_weight: float = 2.0,
) -> np.ndarray:
    """Network-free global descriptor (D,) float32, unit norm, for an RGB uint8 image.

    Two parts, each zero-mean and unit-norm, then concatenated: a blurred colour thumbnail
    (``thumb_size`` W x H; layout-sensitive) and hue/saturation histograms on a
    ``hist_grid`` x ``hist_grid`` grid (square-rooted; tolerant of viewpoint shifts), the latter
    weighted by ``hist_weight``. On the 7-Scenes redkitchen excerpt this pair ranked same-place
    frames above distant ones better than either part alone, gradient histograms or grey thumbnails.
    """
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) RGB image, got shape {img.shape}")
    if img.dtype != np.uint8:
        if np.issubdtype(img.dtype, np.floating) and img.size and float(np.nanmax(img)) <= 1.0:
            img = (np.clip(img, 0, 1) * 255).astype(np.uint8)
        else:
            img = np.clip(img, 0, 255).astype(np.uint8)
    w, h = thumb_size
    thumb = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32)
    thumb = cv2.GaussianBlur(thumb, (0, 0), 0.5 * w / 16)
    small = cv2.resize(img, (160, 120), interpolation=cv2.INTER_AREA)
    hsv = cv2.cvtColor(small, cv2.COLOR_RGB2HSV)
    H, W = hsv.shape[:2]
    hists = []
    for a in range(hist_grid):
        for b in range(hist_grid):
            cell = np.ascontiguousarray(hsv[a * H // hist_grid : (a + 1) * H // hist_grid, b * W // hist_grid : (b + 1) * W // hist_grid])
            hists.append(cv2.calcHist([cell], [0, 1], None, list(hist_bins), [0, 180, 0, 256]).ravel())
    hist = np.sqrt(np.concatenate(hists))
    parts = [_centred_unit(thumb.ravel()), hist_weight * _centred_unit(hist)]
    return _unit(np.concatenate(parts))


def _centred_unit(v: np.ndarray) -> np.ndarray:
    v = v.astype(np.float32) - v.mean(dtype=np.float64)
    return _unit(v)


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return (v / n if n > 1e-12 else v).astype(np.float32)
