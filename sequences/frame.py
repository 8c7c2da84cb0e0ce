"""One frame of a sequence, as every part of scvo sees it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Frame:
    index: int  # position in the sequence (0-based, after any skipped frames are dropped)
    timestamp: float  # seconds
    image: np.ndarray  # (H, W, 3) RGB, uint8 (or float32 in [0, 1] when the sequence was opened so)
    K: np.ndarray  # (3, 3) float64 intrinsics of `image` at its current resolution
    depth: np.ndarray | None = None  # (H, W) float32 metres, 0 = invalid; aligned with `image`
    T_world_cam: np.ndarray | None = None  # (4, 4) float64 ground-truth camera-to-world pose
    mask: np.ndarray | None = None  # (H, W) bool, True on moving objects (when the sequence has masks)
    path: str = ""  # the image file (or "video.mp4#frame") it came from, for messages

    @property
    def size(self) -> tuple[int, int]:
        """(W, H)."""
        return int(self.image.shape[1]), int(self.image.shape[0])
