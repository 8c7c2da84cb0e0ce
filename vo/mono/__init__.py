"""`vo.mono`: monocular tracking from optical flow, geometry for motion, DepthNet for scale (DF-VO style).

- ``vo.mono.config``: ``MonoConfig`` (``VOConfig.mono``) and its sections;
- ``vo.mono.correspondences``: DIS flow, forward-backward check, flow chaining, grid matches;
- ``vo.mono.motion``: essential matrix (R, t direction) and PnP-RANSAC on keyframe depth;
- ``vo.mono.scale``: the essential step's length from DepthNet depth of triangulated inliers;
- ``vo.mono.depth_calibration``: the DepthNet's depth compression (exponent p) estimated and undone;
- ``vo.mono.movers``: pixels whose flow disagrees with the rigid flow (moving objects);
- ``vo.mono.tracker``: ``FlowTracker``, the per-frame model choice (pose mode "flow");
- ``vo.mono.tracks``: points carried from keyframe to keyframe (flow + KLT) for bundle adjustment;
- ``vo.mono.bundle``: the keyframes' final bundle adjustment (GTSAM), the pose graph's lengths kept;
- ``vo.mono.recorder``: per-frame records and the mask overlay images for a person to look at.

``FlowTracker`` is imported lazily (``vo.config`` imports this package for ``MonoConfig``).
"""

from vo.mono.config import (
    BundleConfig,
    CalibrationConfig,
    FlowConfig,
    FlowMaskConfig,
    MonoConfig,
    MotionConfig,
    ScaleConfig,
    TrackConfig,
)

__all__ = [
    "BundleConfig", "CalibrationConfig", "FlowConfig", "FlowMaskConfig", "MonoConfig", "MotionConfig", "ScaleConfig", "TrackConfig",
    "FlowTracker", "FlowTrackOutcome",
]


def __getattr__(name):
    if name in ("FlowTracker", "FlowTrackOutcome"):
        from vo.mono import tracker

        return getattr(tracker, name)
    raise AttributeError(f"module 'vo.mono' has no attribute {name!r}")
