"""Typed state of a VO run: what the loop remembers per frame, its counters, and its result.

- ``FrameRecord``: one small record per processed frame (what re-expression after the final
  optimisation needs: its keyframe and its pose relative to it).
- ``PreviousFrame``: the last processed frame and how it was tracked (a rescue keyframe is made
  from it when the next frame is lost; PoseNet reads its image).
- ``RunStats``: counters the metrics report (losses, mask coverage, loop and covisibility edges).
- ``VOResult``: what ``run_vo`` returns.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sequences.trajectory import Trajectory
from vo.keyframes import Keyframe


@dataclass
class FrameRecord:
    timestamp: float
    index: int  # index of the frame in the sequence
    kf_id: int  # the keyframe it was tracked against (itself when it became one)
    T_kf_frame: np.ndarray  # (4, 4) its pose in the keyframe (translation in the keyframe's depth units)
    status: str  # "ok" | "lost" | "posenet"


@dataclass
class PreviousFrame:
    frame: object  # sequences.Frame
    depth: np.ndarray | None  # the sensor depth it was tracked with (None in monocular mode)
    T_kf: np.ndarray  # its pose in its keyframe
    kf_id: int
    status: str
    result: object | None  # the accepted vo.align AlignResult (None: first frame, PoseNet-only)
    mask: np.ndarray | None  # movers in it


@dataclass
class LoopStats:
    candidates: int = 0  # verified
    accepted: int = 0
    rejected: int = 0
    not_consistent: int = 0  # proposed but not verified (LoopClosureConfig.consistent_queries)


@dataclass
class CovisibilityStats:
    tried: int = 0
    accepted: int = 0


@dataclass
class RunStats:
    frames_lost: int = 0
    # frames whose final pose is PoseNet's in a mode that tracks geometrically (flow / both); a
    # frame tracked again after a rescue keyframe counts once
    posenet_fallbacks: int = 0
    lost_events: list[dict] = field(default_factory=list)  # {"frame": n, "reason": ...}
    mask_fractions: list[float] = field(default_factory=list)  # share of each masked frame covered
    loops: LoopStats = field(default_factory=LoopStats)
    covisibility: CovisibilityStats = field(default_factory=CovisibilityStats)


@dataclass
class VOResult:
    out_dir: Path
    trajectory: Trajectory  # optimised T_world_cam of every processed frame
    keyframes: list[Keyframe]
    metrics: dict
    interrupted: bool = False
    signal: str | None = None  # "SIGINT" | "SIGTERM" when a signal stopped the loop

    @property
    def ate_rmse(self) -> float | None:
        ate = self.metrics.get("ate")
        return None if ate is None else ate["rmse"]
