"""Per-stage wall-clock timings of the VO loop (ms), cheap enough to leave on.

``StageTimer.stage(name)`` is a context manager that adds the elapsed time to ``name``; ``frame()``
returns what the current frame spent per stage (for rerun) and starts the next one. ``summary(n)``
gives per-frame means over ``n`` frames plus per-call statistics.
"""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager

# Stages that are not "tracking" (the >= 15 fps target excludes fusion and logging; the monocular
# bundle adjustment runs once, at the end of the run, like the final map's fusion).
NON_TRACKING_STAGES = ("fusion", "logging", "write", "bundle_adjustment")


class StageTimer:
    def __init__(self):
        self.total_ms: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self.max_ms: dict[str, float] = defaultdict(float)
        self._frame: dict[str, float] = defaultdict(float)

    @contextmanager
    def stage(self, name: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.add(name, 1e3 * (time.perf_counter() - t0))

    def add(self, name: str, ms: float) -> None:
        self.total_ms[name] += ms
        self.calls[name] += 1
        self.max_ms[name] = max(self.max_ms[name], ms)
        self._frame[name] += ms

    def frame(self) -> dict[str, float]:
        """This frame's ms per stage; resets the per-frame accumulator."""
        out = dict(self._frame)
        self._frame.clear()
        return out

    def summary(self, frames: int) -> dict:
        """``per_frame``: total ms / frames per stage; ``per_call``: mean and max ms, call count."""
        n = max(int(frames), 1)
        per_frame = {k: v / n for k, v in sorted(self.total_ms.items())}
        per_call = {
            k: {"mean_ms": self.total_ms[k] / self.calls[k], "max_ms": self.max_ms[k], "calls": self.calls[k]}
            for k in sorted(self.total_ms)
        }
        return {"per_frame": per_frame, "per_call": per_call}

    def tracking_ms(self) -> float:
        """Total ms in every stage except ``NON_TRACKING_STAGES``."""
        return sum(v for k, v in self.total_ms.items() if k not in NON_TRACKING_STAGES)
