"""Three-frame snippets: target t with references t - k and t + k, inside one sequence."""

from __future__ import annotations

import numpy as np


def snippet_targets(num_frames: int, frame_skip: int, start: int = 0, stop: int | None = None,
                    keep: np.ndarray | None = None) -> np.ndarray:
    """Targets t whose snippet (t - k, t, t + k) lies inside frames [start, stop) of the sequence,
    optionally only those where ``keep[t]`` (the static-camera filter)."""
    k = int(frame_skip)
    if k < 1:
        raise ValueError(f"frame_skip must be >= 1, got {frame_skip}")
    stop = num_frames if stop is None else min(int(stop), num_frames)
    t = np.arange(max(0, start) + k, stop - k, dtype=np.int64)
    if keep is not None:
        t = t[np.asarray(keep, bool)[t]]
    return t


def snippet_index(targets_per_sequence: list[np.ndarray]) -> np.ndarray:
    """(M, 2) int64 rows (sequence index, target frame), sequences concatenated in order."""
    rows = [np.stack([np.full(len(t), s, np.int64), np.asarray(t, np.int64)], 1) for s, t in enumerate(targets_per_sequence)]
    return np.concatenate(rows, 0) if rows else np.zeros((0, 2), np.int64)


def snippet_frames(index: np.ndarray, frame_skip: int) -> np.ndarray:
    """(M, 3) frames (t - k, t, t + k) of every snippet (for checks: which frames a split uses)."""
    t = index[:, 1]
    return np.stack([t - frame_skip, t, t + frame_skip], 1)
