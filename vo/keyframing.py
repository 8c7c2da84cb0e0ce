"""Keyframes and edges: a new keyframe's record and prepared aligner, its pose-graph edges.

``KeyframeGraph.add`` turns a frame (with its depth: the sensor's, or DepthNet's in monocular
mode) into a keyframe: its initial world pose composed from the previous keyframe, the previous
keyframe's mover mask completed by the frames' votes (and, monocular, by a depth comparison), the
aligner prepared for it, then the edges (``vo.edges`` information):

- odometry to the previous keyframe (the tracking alignment's information; weak sigmas after a
  tracking loss, PoseNet sigmas for pose mode "posenet");
- covisibility: aligned against a few recent keyframes held in full;
- loop closures: global-descriptor candidates (``vo.loop_closure``, ``vo.descriptors``) verified
  by alignment with stricter gates;

then an iSAM2 update (``vo.pose_graph``; ``vo.poses.ChainedPoses`` without a graph). It owns the
keyframe store (``vo.keyframes.KeyframeStore``) and the graph; the loop reads poses from them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from vo.align import make_aligner
from vo.align.result import invert_se3
from vo.config import VOConfig
from vo.descriptors import NetworkDescriptors
from vo.dynamic_mask import dynamic_mask
from vo.edges import condition_information, relative_depth_scale, sigma_information
from vo.keyframes import Keyframe, KeyframeStore, median_valid_depth, pack_mask
from vo.loop_closure import CandidateConsistency, LoopClosureDetector, thumbnail_descriptor
from vo.mono.two_view import FlowAligner
from vo.pose_graph import PoseGraph
from vo.poses import ChainedPoses, compose_world, relative_in_units
from vo.state import CovisibilityStats, LoopStats
from vo.timing import StageTimer


@dataclass
class NewKeyframe:
    """What ``KeyframeGraph.add`` made: the tracker is set to it next."""

    record: Keyframe
    image: np.ndarray
    depth: np.ndarray
    mask: np.ndarray | None  # movers in it (left out of its alignment reference and fusion)
    aligner: object  # prepared for this keyframe


class KeyframeGraph:
    """The keyframes of a run (``store``), the pose graph over them (``graph``) and the loop-closure
    database. ``cfg``: the resolved configuration the run uses."""

    def __init__(self, sequence, cfg: VOConfig, timer: StageTimer, logger, loop_cfg=None):
        self.cfg = cfg
        self.timer = timer
        self.logger = logger
        self.use_sim3 = cfg.graph.use_sim3
        self.monocular = cfg.monocular
        keep = max(cfg.edges.covisibility_keyframes + 1, cfg.output.live_delay_keyframes + 1, 2)
        self.store = KeyframeStore(sequence, keep_recent=keep, keep_depth=self.monocular)
        self.graph = PoseGraph(cfg.graph) if cfg.edges.use_graph else ChainedPoses()
        self.loop_enabled = cfg.edges.loop_closure and cfg.edges.use_graph
        self.loop_db = LoopClosureDetector(loop_cfg or cfg.loops)
        self.loop_consistency = CandidateConsistency(self.loop_db.cfg)
        self.net_desc = (
            NetworkDescriptors(self.loop_db, cfg.descriptor.network_calibration_keyframes)
            if cfg.descriptor.kind == "network"
            else None
        )
        self.loop_stats = LoopStats()
        self.covis_stats = CovisibilityStats()
        self.K: np.ndarray | None = None  # the run's intrinsics (the first keyframe's)

    # --- poses -------------------------------------------------------------------------------------

    def T_world(self, kf_id: int) -> np.ndarray:
        return self.graph.T_world(kf_id)

    def scale(self, kf_id: int) -> float:
        return self.graph.scale(kf_id)

    def world_pose(self, kf_id: int, T_kf_x: np.ndarray) -> np.ndarray:
        """World pose of x from its pose in keyframe ``kf_id`` (current graph estimate)."""
        return compose_world(self.graph.T_world(kf_id), self.graph.scale(kf_id), T_kf_x)

    def add_mover_votes(self, record: Keyframe, votes: np.ndarray | None) -> None:
        """Add movers found by later frames to a keyframe's fusion mask."""
        if votes is None or not votes.any():
            return
        old = record.mask()
        record.mask_bits = pack_mask(votes if old is None else old | votes)

    # --- a new keyframe ----------------------------------------------------------------------------

    def add(
        self,
        frame,
        depth: np.ndarray,
        T_prev_new: np.ndarray,
        reason: str,
        result,
        mask_cur: np.ndarray | None,
        prev_movers: np.ndarray | None,
        net_desc: np.ndarray | None = None,
        n: int = 0,
    ) -> NewKeyframe:
        """Make ``frame`` the next keyframe. ``T_prev_new``: its pose in the previous keyframe;
        ``result``: the alignment that measured it (None: none, or a tracking loss); ``prev_movers``:
        movers the tracked frames voted for in the previous keyframe; ``n``: the frame count (for
        log messages)."""
        image, K = frame.image, frame.K
        if self.K is None:
            self.K = np.asarray(K, dtype=np.float64)
        cfg = self.cfg
        with self.timer.stage("keyframe"):
            median = median_valid_depth(depth)
            kf_id = len(self.store)
            prev = self.store.last
            scale_prev_new = 1.0
            if prev is None:
                T_world_new, s_world_new = np.eye(4), 1.0
            else:
                _, prev_depth = self.store.load(prev.kf_id)
                if self.use_sim3:
                    scale_prev_new = self.scale_between(prev_depth, depth, T_prev_new)
                if self.monocular and cfg.use_masks and reason != "lost":
                    masks = dynamic_mask(prev_depth, invert_se3(T_prev_new), K, depth * scale_prev_new, cfg.mask)
                    mask_cur = masks.cur if mask_cur is None else (masks.cur | mask_cur)  # | the tracker's flow movers
                    prev_movers = masks.kf if prev_movers is None else prev_movers | masks.kf
                if cfg.use_masks:
                    self.add_mover_votes(prev, prev_movers)
                T_wp, s_wp = self.graph.T_world(prev.kf_id), self.graph.scale(prev.kf_id)
                T_world_new = compose_world(T_wp, s_wp, T_prev_new)
                s_world_new = s_wp * scale_prev_new
            if not cfg.use_masks:
                mask_cur = None
            aligner = make_aligner(cfg.align)
            aligner.set_keyframe(image, depth, K, mask_cur)
            record = Keyframe(kf_id, frame.index, frame.timestamp, median, reason, pack_mask(mask_cur), depth.shape)
            if self.use_sim3:
                self.graph.add_keyframe(kf_id, T_world_new, s_world_new)
            else:
                self.graph.add_keyframe(kf_id, T_world_new)
        if prev is not None:
            with self.timer.stage("graph"):
                info = self._information(result, prev.median_depth, weak=(reason == "lost"))
                self._add_edge(prev.kf_id, kf_id, T_prev_new, info, "odometry", scale_prev_new)
            if cfg.edges.use_graph:
                with self.timer.stage("covisibility"):
                    self._covisibility(kf_id, image, depth, T_world_new, include_prev=(reason == "lost"), prev_id=prev.kf_id)
                if self.loop_enabled:
                    with self.timer.stage("loop"):
                        self._loop_closure(kf_id, image, depth, frame.timestamp, net_desc, T_world_new, n)
        elif self.loop_enabled:
            with self.timer.stage("loop"):
                self._database.add(kf_id, self._descriptor(image, net_desc), frame.timestamp)
        with self.timer.stage("graph"):
            self.graph.update()
        self.store.add(record, image, depth, aligner)
        return NewKeyframe(record, image, depth, mask_cur, aligner)

    # --- edges -------------------------------------------------------------------------------------

    @property
    def _database(self):
        return self.net_desc if self.net_desc is not None else self.loop_db

    def _descriptor(self, image: np.ndarray, net_desc: np.ndarray | None) -> np.ndarray:
        if self.cfg.descriptor.kind == "network" and net_desc is not None:
            return net_desc
        return thumbnail_descriptor(image)

    def _information(self, result, median_depth: float, weak: bool) -> np.ndarray:
        e = self.cfg.edges
        if weak or result is None:
            if self.cfg.pose == "posenet" and not weak:
                return sigma_information(e.posenet_trans_sigma_ratio * median_depth, np.radians(e.posenet_rot_sigma_deg))
            return sigma_information(e.weak_trans_sigma_ratio * median_depth, np.radians(e.weak_rot_sigma_deg))
        return condition_information(result.information, median_depth, e, self.use_sim3)

    def _add_edge(self, i: int, j: int, T_i_j: np.ndarray, info: np.ndarray, kind: str, scale_i_j: float) -> None:
        kw = {"scale_i_j": scale_i_j} if self.use_sim3 else {}
        self.graph.add_edge(i, j, T_i_j, info, kind=kind, **kw)

    def scale_between(self, depth_i: np.ndarray, depth_j: np.ndarray, T_i_j: np.ndarray) -> float:
        """scale_i_j of a Sim(3) edge (1 in SE(3) mode); see ``EdgeConfig.sim3_edge_scale``."""
        e = self.cfg.edges
        if not self.use_sim3 or e.sim3_edge_scale == "one":
            return 1.0
        s, n = relative_depth_scale(depth_i, depth_j, invert_se3(T_i_j), self.K)
        if not n or not (1.0 / e.sim3_scale_clamp <= s <= e.sim3_scale_clamp):
            return 1.0
        return s

    def _depth_for_alignment(self, depth: np.ndarray) -> np.ndarray | None:
        # network depth of two keyframes differs in units: photometric terms only
        return None if self.monocular else depth

    @property
    def _flow_edges(self) -> bool:
        """Covisibility and loop edges from the flow tracker's geometry (``MonoConfig.geometric_edges``)."""
        return self.cfg.pose == "flow" and self.cfg.mono.geometric_edges

    def _covisibility(self, kf_id, image, depth, T_world_new, include_prev: bool, prev_id: int) -> None:
        e = self.cfg.edges
        n = e.covisibility_keyframes + (1 if include_prev else 0)
        for other in self.store.recent(n, exclude=None if include_prev else prev_id):
            oid = other.record.kf_id
            T_o_new = relative_in_units(self.graph.T_world(oid), self.graph.scale(oid), T_world_new)
            self.covis_stats.tried += 1
            aligner = other.aligner
            if self._flow_edges:
                aligner = FlowAligner(self.cfg)
                aligner.set_keyframe(other.image, other.depth, self.K, other.record.mask())
            r = aligner.align(image, self._depth_for_alignment(depth), T_o_new)
            if not (r.success and r.valid_ratio >= e.covisibility_min_valid_ratio):
                continue
            s = self.scale_between(other.depth, depth, r.T_kf_cur)
            info = condition_information(r.information, other.record.median_depth, e, self.use_sim3)
            self._add_edge(oid, kf_id, r.T_kf_cur, info, "covisibility", s)
            self.covis_stats.accepted += 1

    def _loop_closure(self, kf_id, image, depth, timestamp, net_desc, T_world_new, n: int) -> None:
        e = self.cfg.edges
        desc = self._descriptor(image, net_desc)
        proposed = self._database.query(desc, kf_id, timestamp)
        verify = self.loop_consistency.filter(proposed)
        self.loop_stats.not_consistent += len(proposed) - len(verify)
        for cand, sim in verify:
            self.loop_stats.candidates += 1
            rec = self.store.records[cand]
            img_c, depth_c = self.store.load(cand)
            aligner = FlowAligner(self.cfg) if self._flow_edges else make_aligner(self.loop_align_config(rec.median_depth))
            aligner.set_keyframe(img_c, depth_c, self.K, rec.mask())
            T_est = relative_in_units(self.graph.T_world(cand), self.graph.scale(cand), T_world_new)
            accepted = None
            for T_init in (T_est, np.eye(4)):
                r = aligner.align(image, self._depth_for_alignment(depth), T_init)
                ok = (
                    r.success
                    and r.inlier_ratio >= e.loop_min_inlier_ratio
                    and r.valid_ratio >= e.loop_min_valid_ratio
                    and np.linalg.norm(r.T_kf_cur[:3, 3]) <= e.loop_max_translation_ratio * rec.median_depth
                )
                if ok:
                    accepted = r
                    break
            if accepted is None:
                self.loop_stats.rejected += 1
                continue
            s = self.scale_between(depth_c, depth, accepted.T_kf_cur)
            info = condition_information(accepted.information, rec.median_depth, e, self.use_sim3)
            self._add_edge(cand, kf_id, accepted.T_kf_cur, info, "loop", s)
            self.loop_stats.accepted += 1
            self.logger.log_event(f"loop closure: keyframe {kf_id} (frame {n}) -> keyframe {cand} (similarity {sim:.2f})")
        self._database.add(kf_id, desc, timestamp)

    def loop_align_config(self, median_depth: float):
        """The aligner for loop verification: it may start far from the answer (drift, or identity),
        so its divergence gates are wider; acceptance is then judged by ``EdgeConfig.loop_*``."""
        e, a = self.cfg.edges, self.cfg.align
        gates = {"max_translation_change": e.loop_align_max_change_ratio * median_depth,
                 "max_rotation_change_deg": e.loop_align_max_rotation_deg}
        return dataclasses.replace(a, direct=dataclasses.replace(a.direct, **gates),
                                   open3d=dataclasses.replace(a.open3d, **gates))
