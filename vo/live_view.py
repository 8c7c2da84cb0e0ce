"""What the loop shows in rerun while it runs (``vo.rerun_log.RerunLogger`` does the logging):
per frame the camera, image, depth, mask and timings; now and then the live trajectory and the
ground truth mapped into the estimate's world (its first camera); at the end the optimised
trajectory, graph and map. Ground truth is only displayed, never used by the estimate."""

from __future__ import annotations

import numpy as np

from vo.align.result import invert_se3


class LiveView:
    def __init__(self, logger, sequence, timer):
        self.logger = logger
        self.timer = timer
        self._gt = sequence.gt_poses if sequence.ground_truth is not None else None
        self._gt_anchor: np.ndarray | None = None  # maps ground truth into the estimate's world
        self.live_positions: list[np.ndarray] = []

    @property
    def enabled(self) -> bool:
        return self.logger.enabled

    def _gt_in_est_world(self, idx: int) -> None:
        if self._gt is None or not np.isfinite(self._gt[idx, 0, 0]):
            return
        if self._gt_anchor is None:
            self._gt_anchor = invert_se3(self._gt[idx])  # the estimate's world is the first frame's camera

    def frame(self, n: int, frame, T_world_cur: np.ndarray, depth: np.ndarray | None, mask_cur) -> None:
        """Frame ``n`` (processed count) at its live pose; ``depth``: what to show (None: none)."""
        self.live_positions.append(T_world_cur[:3, 3].copy())
        if not self.logger.enabled:
            return
        with self.timer.stage("logging"):
            lg = self.logger
            lg.set_frame(n, frame.timestamp)
            lg.log_frame(frame.image, frame.K, T_world_cur, depth, mask_cur)
            self._gt_in_est_world(frame.index)
            lg.log_timings(self.timer.frame())
            if lg.trajectory_due():
                lg.log_trajectory("estimated", np.asarray(self.live_positions))
                if self._gt is not None and self._gt_anchor is not None:
                    gt = self._gt[: frame.index + 1]
                    gt = gt[np.isfinite(gt[:, 0, 0])]
                    lg.log_trajectory("ground_truth", (self._gt_anchor @ gt)[:, :3, 3])

    def final(self, positions: np.ndarray, frame_indices: list[int], T_world_kf: dict, edges, mesh) -> None:
        """The optimised trajectory, graph and map; closes the recording."""
        if not self.logger.enabled:
            return
        with self.timer.stage("logging"):
            lg = self.logger
            lg.log_trajectory("estimated", positions)
            if self._gt is not None and self._gt_anchor is not None:
                gt = self._gt[frame_indices]
                gt = gt[np.isfinite(gt[:, 0, 0])]
                lg.log_trajectory("ground_truth", (self._gt_anchor @ gt)[:, :3, 3])
            lg.log_graph(T_world_kf, edges)
            if mesh is not None:
                lg.log_map(mesh, final=True)
            lg.close()
