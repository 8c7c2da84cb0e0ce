"""Compatibility module: the VO loop now lives in stage modules.

- ``vo.run_loop``: ``run_vo``, ``VisualOdometry`` (per-frame loop, end of run), ``build_predictor``;
- ``vo.keyframing``: keyframes and their pose-graph edges (odometry, covisibility, loop closures);
- ``vo.mapping``: live TSDF fusion and ``fuse_keyframes`` (the final map of a finished run);
- ``vo.report``: keyframes.txt / graph.json, metrics, ATE/RPE and map evaluation, plots;
- ``vo.state``: typed run state (``FrameRecord``, ``PreviousFrame``, ``RunStats``, ``VOResult``).
"""

from vo.run_loop import VisualOdometry, build_predictor, run_vo
from vo.state import VOResult

__all__ = ["VOResult", "VisualOdometry", "build_predictor", "run_vo"]
