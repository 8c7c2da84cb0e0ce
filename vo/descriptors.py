"""Network descriptors for loop-closure candidates: DepthNet's pooled features, centred."""

from __future__ import annotations

import numpy as np

from vo.loop_closure import LoopClosureDetector


class NetworkDescriptors:
    """DepthNet's pooled features, centred by the mean of the first keyframes, into a loop database.

    Pooled ReLU features of every image point the same way (cosine similarities all ~0.9), so the
    raw vectors cannot separate places; centring removes that common part. Keyframes seen before the
    mean is known are added once it is.
    """

    def __init__(self, detector: LoopClosureDetector, calibration: int):
        self.detector = detector
        self.calibration = max(int(calibration), 1)
        self._buffer: list[tuple[int, np.ndarray, float]] = []
        self.mean: np.ndarray | None = None

    def _centred(self, d: np.ndarray) -> np.ndarray:
        c = d - self.mean
        return c if np.linalg.norm(c) > 1e-9 else d

    def query(self, descriptor: np.ndarray, kf_id: int, timestamp: float):
        if self.mean is None:
            return []
        return self.detector.query(self._centred(descriptor), kf_id, timestamp)

    def add(self, kf_id: int, descriptor: np.ndarray, timestamp: float) -> None:
        if self.mean is not None:
            self.detector.add(kf_id, self._centred(descriptor), timestamp)
            return
        self._buffer.append((kf_id, np.asarray(descriptor, np.float32), timestamp))
        if len(self._buffer) >= self.calibration:
            self.mean = np.mean([d for _, d, _ in self._buffer], axis=0)
            for k, d, t in self._buffer:
                self.detector.add(k, self._centred(d), t)
            self._buffer = []
