"""``FlowAligner``: the flow tracker's geometry between two views, behind the aligner interface.

Covisibility edges (a new keyframe against recent ones) and loop-closure verification call
``aligner.set_keyframe(image, depth, K, mask)`` then ``aligner.align(image, depth, T_init)``. With
the monocular flow tracker, photometric direct alignment on network depth pulled the graph
(``vo.config.FLOW_DEFAULTS``); this aligner answers with the tracker's own models instead: DIS
flow from the keyframe to the other image (started at the rigid flow of the keyframe depth under
``T_init``, as two keyframes can be further apart than DIS's pyramid reaches), KLT, the essential
matrix with DepthNet scale (or PnP on the keyframe depth), in the keyframe's depth units.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from vo.align.result import AlignResult, failed_result, invert_se3
from vo.config import VOConfig
from vo.edges import direction_information
from vo.keyframes import median_valid_depth

GEOMETRIC = ("essential", "rotation_pnp", "pnp")


class FlowAligner:
    def __init__(self, cfg: VOConfig):
        # two keyframes may be further apart than two frames: wider sanity bounds (the caller's
        # acceptance gates judge the result)
        tracker = dataclasses.replace(cfg.tracker, max_frame_translation_ratio=1.0, max_frame_rotation_deg=45.0)
        self.cfg = dataclasses.replace(cfg, tracker=tracker)
        self._kf = None

    def set_keyframe(self, image, depth, K, exclude_mask=None) -> None:
        if depth is None:
            raise ValueError("FlowAligner.set_keyframe needs the keyframe's depth (the scale comes from it)")
        self._kf = (image, np.asarray(depth, np.float32), np.asarray(K, np.float64), exclude_mask)

    def align(self, image, depth=None, T_init=None, exclude_mask=None) -> AlignResult:
        """T_kf_cur of ``image`` from flow geometry (``success`` False when no geometric model holds)."""
        from vo.mono.movers import rigid_flow
        from vo.mono.tracker import FlowTracker  # imported here: the tracker imports the vo.align package

        if self._kf is None:
            raise RuntimeError("FlowAligner.align before set_keyframe")
        kf_image, kf_depth, K, kf_mask = self._kf
        tracker = FlowTracker(self.cfg)
        tracker.set_keyframe(kf_image, kf_depth, K, median_valid_depth(kf_depth), kf_mask)
        T0 = np.eye(4) if T_init is None else np.asarray(T_init, np.float64)
        init = None
        if T_init is not None:
            init, ok = rigid_flow(kf_depth, invert_se3(T0), K)
            init[~ok] = np.median(init[ok], axis=0) if ok.any() else 0.0
        out = tracker.track(image, init_flow=init)
        if out.model not in GEOMETRIC or out.result is None:
            reason = out.result.reason if out.result is not None else "low_inliers"
            return failed_result(T0, reason, "flow", num_points=out.matches)
        r = out.result
        mono, median = self.cfg.mono, tracker.median_depth
        info = direction_information(out.T_kf_cur, mono.trans_sigma_ratio * median, mono.geometric_edge_length_sigma_ratio * median,
                                     np.radians(mono.rot_sigma_deg))
        return AlignResult(out.T_kf_cur, info, True, "ok", inlier_ratio=out.inlier_ratio,
                           valid_ratio=r.valid_ratio, num_points=out.matches, method="flow")
