"""`vo`: the visual-odometry loop and its stages.

- ``run_vo(sequence, cfg, out_dir, predictor=None, progress=True) -> VOResult`` (``vo.run_loop``),
  configured by ``VOConfig`` (``vo.config``); ``scvo run`` / ``scvo demo`` wrap it.
- The loop's stages: ``vo.run_loop`` (per frame: track, decide keyframes; end of run),
  ``vo.keyframing`` (a new keyframe and its pose-graph edges), ``vo.mapping`` (live fusion and
  ``fuse_keyframes``, the final map of a finished run), ``vo.report`` (metrics, evaluation,
  plots), ``vo.live_view`` (rerun), ``vo.state`` (typed run state).
- Their components: ``vo.tracker`` (frame-to-keyframe tracking), ``vo.keyframes`` (keyframe
  decisions and bounded storage), ``vo.edges`` (pose-graph edge measurements), ``vo.align``
  (direct / Open3D alignment), ``vo.dynamic_mask``, ``vo.pose_graph`` (GTSAM), ``vo.loop_closure``,
  ``vo.fusion`` (Open3D TSDF), ``vo.map_eval``, ``vo.rerun_log``; ``vo.timing``, ``vo.outputs``.

Heavy names are imported lazily (``from vo import run_vo`` imports the loop on first use).
"""

import os

# Open3D's (and torch's) OpenMP threads spin-wait by default; on a small shared machine that made
# TSDF integration ~20x slower. libgomp reads this when it loads, so it is set before anything
# below can import torch or open3d.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

_LAZY = {
    "run_vo": "vo.run_loop",
    "VOResult": "vo.state",
    "VisualOdometry": "vo.run_loop",
    "fuse_keyframes": "vo.mapping",
    "VOConfig": "vo.config",
    "load_vo_config": "vo.config",
}

__all__ = list(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'vo' has no attribute {name!r}")
