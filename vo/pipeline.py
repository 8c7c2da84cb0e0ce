"""The VO loop: frames in, an optimised trajectory, a map and metrics out.

``run_vo(sequence, cfg, out_dir, predictor=None, progress=True) -> VOResult`` (``scvo run`` is a
thin wrapper). Per frame (``VisualOdometry.process``):

1. read (any ``sequences.open_sequence`` format; the Sequence resizes to the processing size, K follows);
2. initial pose: PoseNet ``T_prev_cur`` when the pose mode uses it, else constant velocity;
3. dense direct alignment against the current keyframe (prepared once per keyframe), re-aligned
   with the moving-object mask when it grew (``vo.tracker``);
4. tracking-quality checks; a lost frame keeps a finite pose (PoseNet / constant velocity) and
   repeated losses start a new keyframe, re-anchored by a weak edge and by alignment against
   recent keyframes;
5. keyframe decision (motion / overlap / inliers, ``vo.keyframes``); on a new keyframe: DepthNet
   (monocular) or the sensor depth, its mask, a GTSAM odometry edge with the (conditioned)
   alignment information, covisibility edges to a few recent keyframes, loop-closure candidates
   from a global descriptor verified by alignment, an iSAM2 update (``vo.pose_graph``; Sim(3)
   in monocular mode, the keyframe depth scales measured per edge);
6. live TSDF fusion of keyframes a few keyframes late (for rerun's map), rerun logging.

At the end (``finish``, also after Ctrl-C): a full Levenberg-Marquardt pass, non-keyframe poses
re-expressed against their optimised keyframes, ``trajectory.txt`` rewritten atomically, and the
map re-fused from every keyframe with its final pose and mask (a TSDF cannot un-integrate; the
keyframes' images and sensor depth are re-read from the sequence so memory stays flat), then
metrics (ATE/RPE as ``scvo eval`` computes them, map accuracy on synthetic sequences), plots and
the rerun recording. Files: ``vo.outputs``.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from depth.config import save_config
from sequences.trajectory import Trajectory, TumTrajectoryWriter, write_tum_trajectory
from vo import outputs
from vo.align import make_aligner
from vo.align.result import invert_se3
from vo.config import VOConfig
from vo.dynamic_mask import dynamic_mask
from vo.edges import condition_information, relative_depth_scale, sigma_information
from vo.keyframes import Keyframe, KeyframeStore, keyframe_reason, median_valid_depth, pack_mask
from vo.descriptors import NetworkDescriptors
from vo.loop_closure import LoopClosureDetector, thumbnail_descriptor
from vo.pose_graph import PoseGraph, reexpress_non_keyframes
from vo.poses import ChainedPoses, compose_world, relative_in_units
from vo.rerun_log import RerunLogger
from vo.timing import StageTimer
from vo.tracker import Tracker


@dataclass
class VOResult:
    out_dir: Path
    trajectory: Trajectory  # optimised T_world_cam of every processed frame
    keyframes: list[Keyframe]
    metrics: dict
    interrupted: bool = False

    @property
    def ate_rmse(self) -> float | None:
        ate = self.metrics.get("ate")
        return None if ate is None else ate["rmse"]


# --- the loop ----------------------------------------------------------------------------------------


class VisualOdometry:
    """State of one VO run; ``process(frame)`` per frame, then ``finish()``."""

    def __init__(
        self,
        sequence,
        cfg: VOConfig,
        out_dir: str | os.PathLike,
        predictor=None,
        rerun: tuple[str, str | None] = ("off", None),
        progress: bool = False,
    ):
        cfg = cfg.resolve(sequence.has_depth, str(sequence.path), has_network=predictor is not None)
        if cfg.needs_network and predictor is None:
            raise ValueError("this configuration needs a DepthPredictor (monocular mode needs --checkpoint)")
        if cfg.needs_network and cfg.pose in ("posenet", "both") and getattr(predictor, "pose_net", None) is None:
            raise ValueError(f"pose '{cfg.pose}' needs a checkpoint with a PoseNet")
        self.seq = sequence
        self.cfg = cfg
        self.predictor = predictor
        self.progress = progress
        self.out = outputs.ensure_out_dir(out_dir)
        self.timer = StageTimer()
        self.monocular = cfg.monocular

        # stage configs as this mode uses them
        align_cfg = cfg.align
        mask_cfg = cfg.mask
        graph_cfg = cfg.graph
        self.fusion_cfg = cfg.tsdf
        if self.monocular:
            mc = predictor.model_config
            align_cfg = dataclasses.replace(
                cfg.align,
                direct=dataclasses.replace(
                    cfg.align.direct,
                    min_depth=mc.min_depth,
                    max_depth=mc.max_depth,
                    max_geometric_median=cfg.net.max_geometric_median,
                ),
            )
            mask_cfg = dataclasses.replace(
                cfg.mask, ddiff_threshold=cfg.net.ddiff_threshold, min_depth=mc.min_depth, max_depth=mc.max_depth
            )
            graph_cfg = dataclasses.replace(cfg.graph, use_sim3=True)  # monocular scale drifts
            self.fusion_cfg = cfg.net.fusion
        self.run_cfg = dataclasses.replace(cfg, align=align_cfg, mask=mask_cfg, graph=graph_cfg)
        self.use_sim3 = graph_cfg.use_sim3
        self.tracker = Tracker(self.run_cfg)
        keep = max(cfg.edges.covisibility_keyframes + 1, cfg.output.live_delay_keyframes + 1, 2)
        self.store = KeyframeStore(sequence, keep_recent=keep, keep_depth=self.monocular)
        self.graph = PoseGraph(graph_cfg) if cfg.edges.use_graph else ChainedPoses()
        self.loop_enabled = cfg.edges.loop_closure and cfg.edges.use_graph
        loop_cfg = cfg.loops
        if cfg.descriptor.kind == "network":
            loop_cfg = dataclasses.replace(cfg.loops, similarity_threshold=cfg.descriptor.network_similarity_threshold)
        self.loop_db = LoopClosureDetector(loop_cfg)
        self.net_desc = (
            NetworkDescriptors(self.loop_db, cfg.descriptor.network_calibration_keyframes)
            if cfg.descriptor.kind == "network"
            else None
        )

        mode, path = rerun
        self.logger = RerunLogger(mode, path, cfg=cfg.rerun)
        self.rerun_mode, self.rerun_path = mode, path
        live = cfg.output.live_fusion
        self.live_fusion = None
        if cfg.fusion and (live == "on" or (live == "auto" and self.logger.enabled)):
            from vo.fusion import TsdfFusion

            self.live_fusion = TsdfFusion(self.fusion_cfg)
        self._live_pending: deque[int] = deque()

        save_config(cfg, self.out / outputs.CONFIG)
        self.traj_writer = TumTrajectoryWriter(
            self.out / outputs.TRAJECTORY, header=f"scvo run {sequence.name}: live (pre-optimisation) poses"
        )

        # one small record per processed frame (what re-expression needs), appended in one step:
        # (timestamp, sequence index, keyframe id, T_kf_frame, status)
        self.frames: list[tuple[float, int, int, np.ndarray, str]] = []
        self.live_positions: list[np.ndarray] = []
        self.frames_lost = 0
        self.mask_fractions: list[float] = []
        self.lost_events: list[dict] = []
        self.loop_stats = {"candidates": 0, "accepted": 0, "rejected": 0}
        self.covis_stats = {"tried": 0, "accepted": 0}
        self.prev: dict | None = None  # the previous frame and how it was tracked (rescue keyframes)
        self.kf_id: int | None = None  # current keyframe
        self.frames_since_kf = 0
        self.K: np.ndarray | None = None
        self._gt = sequence.gt_poses if sequence.ground_truth is not None else None
        self._gt_anchor: np.ndarray | None = None  # maps GT into the estimate's world (for rerun)
        self.describe = sequence.describe()
        self.t_start = time.perf_counter()
        self.t_loop_end: float | None = None
        self.n = 0  # frames processed

    # --- depth, descriptors ------------------------------------------------------------------------

    def _network(self, image: np.ndarray, K: np.ndarray, descriptor: bool):
        with self.timer.stage("depthnet"):
            p = self.predictor.predict(image, K, descriptor=descriptor)
        return p.depth[0], (None if p.descriptor is None else p.descriptor[0])

    def _descriptor(self, image: np.ndarray, net_desc: np.ndarray | None) -> np.ndarray:
        if self.cfg.descriptor.kind == "network" and net_desc is not None:
            return net_desc
        return thumbnail_descriptor(image)

    # --- keyframes ---------------------------------------------------------------------------------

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

    def _scale_between(self, depth_i: np.ndarray, depth_j: np.ndarray, T_i_j: np.ndarray) -> float:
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

    def _make_keyframe(self, frame, depth_sensor, T_prev_new, reason: str, result, mask_cur) -> bool:
        """Turn the current frame into a keyframe. Returns False when it cannot be one (no depth)."""
        image, K = frame.image, frame.K
        net_desc = None
        if self.monocular:
            want = self.cfg.descriptor.kind == "network"
            depth, net_desc = self._network(image, K, want)
        else:
            depth = depth_sensor
            if depth is None or float((depth > 0).mean()) < self.cfg.tracker.min_keyframe_depth_ratio:
                return False
        with self.timer.stage("keyframe"):
            median = median_valid_depth(depth)
            kf_id = len(self.store)
            prev = self.store.last
            scale_prev_new = 1.0
            if prev is None:
                T_world_new, s_world_new = np.eye(4), 1.0
            else:
                prev_img, prev_depth = self.store.load(prev.kf_id)
                if self.use_sim3:
                    scale_prev_new = self._scale_between(prev_depth, depth, T_prev_new)
                prev_movers = self.tracker.keyframe_mover_votes()
                if self.monocular and self.cfg.use_masks and reason != "lost":
                    masks = dynamic_mask(
                        prev_depth, invert_se3(T_prev_new), K, depth * scale_prev_new, self.run_cfg.mask
                    )
                    mask_cur = masks.cur
                    prev_movers = masks.kf if prev_movers is None else prev_movers | masks.kf
                if self.cfg.use_masks and prev_movers is not None and prev_movers.any():
                    old = prev.mask()
                    prev.mask_bits = pack_mask(prev_movers if old is None else old | prev_movers)
                T_wp, s_wp = self.graph.T_world(prev.kf_id), self.graph.scale(prev.kf_id)
                T_world_new = compose_world(T_wp, s_wp, T_prev_new)
                s_world_new = s_wp * scale_prev_new
            if not self.cfg.use_masks:
                mask_cur = None
            aligner = make_aligner(self.run_cfg.align)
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
            if self.cfg.edges.use_graph:
                with self.timer.stage("covisibility"):
                    self._covisibility(kf_id, image, depth, T_world_new, s_world_new, include_prev=(reason == "lost"), prev_id=prev.kf_id)
                if self.loop_enabled:
                    with self.timer.stage("loop"):
                        self._loop_closure(kf_id, image, depth, frame.timestamp, net_desc, T_world_new)
        elif self.loop_enabled:
            with self.timer.stage("loop"):
                self._add_descriptor(kf_id, image, net_desc, frame.timestamp)
        with self.timer.stage("graph"):
            self.graph.update()
        self.store.add(record, image, depth, aligner)
        self.tracker.set_keyframe(image, depth, K, median, mask_cur, aligner=aligner)
        self.kf_id = kf_id
        self.frames_since_kf = 0
        if self.logger.enabled:
            with self.timer.stage("logging"):
                self.logger.log_graph(self.graph.all_poses(), self.graph.edges)
        if self.live_fusion is not None:
            self._live_pending.append(kf_id)
            while len(self._live_pending) > self.cfg.output.live_delay_keyframes:
                self._live_integrate(self._live_pending.popleft())
        return True

    def _covisibility(self, kf_id, image, depth, T_world_new, s_world_new, include_prev: bool, prev_id: int) -> None:
        e = self.cfg.edges
        n = e.covisibility_keyframes + (1 if include_prev else 0)
        for other in self.store.recent(n, exclude=None if include_prev else prev_id):
            oid = other.record.kf_id
            T_o_new = relative_in_units(self.graph.T_world(oid), self.graph.scale(oid), T_world_new)
            self.covis_stats["tried"] += 1
            r = other.aligner.align(image, self._depth_for_alignment(depth), T_o_new)
            if not (r.success and r.valid_ratio >= e.covisibility_min_valid_ratio):
                continue
            s = self._scale_between(other.depth, depth, r.T_kf_cur)
            info = condition_information(r.information, other.record.median_depth, e, self.use_sim3)
            self._add_edge(oid, kf_id, r.T_kf_cur, info, "covisibility", s)
            self.covis_stats["accepted"] += 1

    def _add_descriptor(self, kf_id, image, net_desc, timestamp) -> np.ndarray:
        desc = self._descriptor(image, net_desc)
        if self.net_desc is not None:
            self.net_desc.add(kf_id, desc, timestamp)
        else:
            self.loop_db.add(kf_id, desc, timestamp)
        return desc

    def _loop_closure(self, kf_id, image, depth, timestamp, net_desc, T_world_new) -> None:
        e = self.cfg.edges
        desc = self._descriptor(image, net_desc)
        db = self.net_desc if self.net_desc is not None else self.loop_db
        candidates = db.query(desc, kf_id, timestamp)
        for cand, sim in candidates:
            self.loop_stats["candidates"] += 1
            rec = self.store.records[cand]
            img_c, depth_c = self.store.load(cand)
            aligner = make_aligner(self._loop_align_cfg(rec.median_depth))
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
                self.loop_stats["rejected"] += 1
                continue
            s = self._scale_between(depth_c, depth, accepted.T_kf_cur)
            info = condition_information(accepted.information, rec.median_depth, e, self.use_sim3)
            self._add_edge(cand, kf_id, accepted.T_kf_cur, info, "loop", s)
            self.loop_stats["accepted"] += 1
            self.logger.log_event(f"loop closure: keyframe {kf_id} (frame {self.n}) -> keyframe {cand} (similarity {sim:.2f})")
        if self.net_desc is not None:
            self.net_desc.add(kf_id, desc, timestamp)
        else:
            self.loop_db.add(kf_id, desc, timestamp)

    def _loop_align_cfg(self, median_depth: float):
        """The aligner for loop verification: it may start far from the answer (drift, or identity),
        so its divergence gates are wider; acceptance is then judged by ``EdgeConfig.loop_*``."""
        e, a = self.cfg.edges, self.run_cfg.align
        gates = {"max_translation_change": e.loop_align_max_change_ratio * median_depth,
                 "max_rotation_change_deg": e.loop_align_max_rotation_deg}
        return dataclasses.replace(a, direct=dataclasses.replace(a.direct, **gates),
                                   open3d=dataclasses.replace(a.open3d, **gates))

    def _live_integrate(self, kf_id: int) -> None:
        with self.timer.stage("fusion"):
            image, depth = self.store.load(kf_id)
            rec = self.store.records[kf_id]
            s = self.graph.scale(kf_id)
            self.live_fusion.integrate(image, depth * s, self.K, self.graph.T_world(kf_id), rec.mask())
        if self.logger.map_due(len(self.store)):
            with self.timer.stage("logging"):
                self.logger.log_map(self.live_fusion.extract_mesh())

    # --- per frame ---------------------------------------------------------------------------------

    def process(self, frame) -> None:
        n = self.n
        image = frame.image
        depth_sensor = frame.depth if not self.monocular else None
        if self.K is None:
            self.K = np.asarray(frame.K, dtype=np.float64)
        status = "ok"
        result = None
        if self.kf_id is None:
            made = self._make_keyframe(frame, depth_sensor, np.eye(4), "first", None, None)
            if not made:
                raise ValueError(f"{frame.path}: the first frame has too little valid depth to start tracking")
            T_kf_cur, mask_cur = np.eye(4), None
        else:
            T_prev_cur_pn = None
            if self.predictor is not None and self.cfg.pose in ("posenet", "both"):
                with self.timer.stage("posenet"):
                    T_prev_cur_pn = self.predictor.predict_pose(image, self.prev["frame"].image)
            outcome = self.tracker.track(image, depth_sensor, T_prev_cur_pn, timer=self.timer)
            self.frames_since_kf += 1
            if outcome.lost and self._rescue_keyframe():
                # the previous frame is the keyframe now: track against it
                self.tracker.prev_mask = self.prev["mask"]
                outcome = self.tracker.track(image, depth_sensor, T_prev_cur_pn, timer=self.timer)
                self.frames_since_kf = 1
            T_kf_cur, mask_cur = outcome.T_kf_cur, outcome.mask_cur
            result = outcome.result
            reason = None
            if outcome.lost:
                status = "lost"
                self.frames_lost += 1
                why = result.reason if result is not None else "no alignment"
                self.lost_events.append({"frame": n, "reason": why})
                self.logger.log_event(f"tracking lost at frame {n} ({why})", level="WARN")
                if self.tracker.consecutive_lost >= self.cfg.tracker.lost_frames_before_new_keyframe:
                    reason = "lost"
            elif outcome.status == "posenet":
                status = "posenet"
                reason = keyframe_reason(T_kf_cur, None, None, self.frames_since_kf, self.tracker.median_depth, self.cfg.keyframes)
            else:
                inl = result.inlier_ratio if result.method == "direct" else None
                reason = keyframe_reason(
                    T_kf_cur, result.valid_ratio, inl, self.frames_since_kf, self.tracker.median_depth, self.cfg.keyframes
                )
            if reason is not None:
                if self._make_keyframe(frame, depth_sensor, T_kf_cur, reason, result, mask_cur):
                    if reason == "lost":
                        self.tracker.consecutive_lost = 0
                        self.logger.log_event(f"new keyframe {self.kf_id} after tracking loss (frame {n})", level="WARN")
                    T_kf_cur = np.eye(4)
        # record the frame
        kf = self.kf_id
        T_world_cur = compose_world(self.graph.T_world(kf), self.graph.scale(kf), T_kf_cur)
        self.frames.append((float(frame.timestamp), int(frame.index), kf, T_kf_cur.copy(), status))
        if mask_cur is not None:
            self.mask_fractions.append(float(mask_cur.mean()))
        with self.timer.stage("write"):
            self.traj_writer.write(frame.timestamp, T_world_cur)
        self.live_positions.append(T_world_cur[:3, 3].copy())
        if self.logger.enabled:
            with self.timer.stage("logging"):
                self._log_frame(frame, T_world_cur, mask_cur)
        self.prev = {"frame": frame, "depth": depth_sensor, "T_kf": T_kf_cur, "kf": kf, "status": status,
                     "result": result, "mask": mask_cur}
        self.n += 1

    def _rescue_keyframe(self) -> bool:
        """The current frame was lost but the previous one tracked: make the previous frame a
        keyframe (its alignment is still good) so the current frame can be tracked against a view
        closer to it. Returns whether a keyframe was made."""
        p = self.prev
        if p is None or p["status"] != "ok" or p["kf"] != self.kf_id or p["result"] is None:
            return False
        if np.allclose(p["T_kf"], np.eye(4)):  # the previous frame is the keyframe already
            return False
        if not self._make_keyframe(p["frame"], p["depth"], p["T_kf"], "rescue", p["result"], p["mask"]):
            return False
        stamp, idx, _, _, st = self.frames[-1]
        self.frames[-1] = (stamp, idx, self.kf_id, np.eye(4), st)  # its record: the keyframe itself
        self.tracker.consecutive_lost = 0
        self.logger.log_event(f"tracking failed at frame {self.n}: previous frame {idx} became keyframe {self.kf_id}", level="WARN")
        return True

    def _gt_in_est_world(self, idx: int) -> np.ndarray | None:
        if self._gt is None or not np.isfinite(self._gt[idx, 0, 0]):
            return None
        if self._gt_anchor is None:
            # the estimate's world is the first frame's camera
            self._gt_anchor = invert_se3(self._gt[idx])
        return self._gt_anchor @ self._gt[idx]

    def _log_frame(self, frame, T_world_cur, mask_cur) -> None:
        lg = self.logger
        lg.set_frame(self.n, frame.timestamp)
        depth = frame.depth
        if self.monocular:  # network depth exists at keyframes only
            last = self.store.last
            depth = self.store.full(last.kf_id).depth if last is not None and last.frame_index == frame.index else None
        lg.log_frame(frame.image, frame.K, T_world_cur, depth, mask_cur)
        self._gt_in_est_world(frame.index)
        lg.log_timings(self.timer.frame())
        if lg.trajectory_due():
            lg.log_trajectory("estimated", np.asarray(self.live_positions))
            if self._gt is not None and self._gt_anchor is not None:
                gt = self._gt[: frame.index + 1]
                gt = gt[np.isfinite(gt[:, 0, 0])]
                lg.log_trajectory("ground_truth", (self._gt_anchor @ gt)[:, :3, 3])

    # --- end of run --------------------------------------------------------------------------------

    def close(self) -> None:
        """Release files and the viewer connection without writing results (after an error)."""
        self.traj_writer.close()
        self.logger.close()

    def finish(self, interrupted: bool = False) -> VOResult:
        self.t_loop_end = time.perf_counter()
        self.traj_writer.close()
        n = self.n = len(self.frames)  # frames fully recorded
        metrics: dict = {"interrupted": bool(interrupted), "frames": n}
        if n == 0:
            outputs.write_json(self.out / outputs.METRICS, {**metrics, "frames_tracked": 0, "fps": 0.0, "timings_ms": {}})
            self.logger.close()
            return VOResult(self.out, Trajectory(np.zeros(0), np.zeros((0, 4, 4))), [], metrics, interrupted)

        with self.timer.stage("final_optimization"):
            self.graph.optimize_full()
            T_world_kf = self.graph.all_poses()
            scales = self.graph.all_scales()
            refs = {i: (rec[2], rec[3]) for i, rec in enumerate(self.frames)}
            world = reexpress_non_keyframes(refs, T_world_kf, scales if self.use_sim3 else None)
        traj = Trajectory(np.asarray([rec[0] for rec in self.frames]), np.stack([world[i] for i in range(n)]))
        records = list(self.store.records.values())
        with self.timer.stage("write"):
            write_tum_trajectory(self.out / outputs.TRAJECTORY, traj, header=f"scvo run {self.seq.name}: optimised poses")
            kf_traj = Trajectory(np.asarray([r.timestamp for r in records]), np.stack([T_world_kf[r.kf_id] for r in records]))
            write_tum_trajectory(self.out / outputs.KEYFRAMES, kf_traj, header=f"scvo run {self.seq.name}: keyframes (optimised)")
            outputs.write_json(
                self.out / outputs.GRAPH,
                {
                    "sim3": self.use_sim3,
                    "keyframes": [
                        {"id": r.kf_id, "frame": r.frame_index, "timestamp": r.timestamp, "reason": r.reason,
                         "median_depth": r.median_depth, "scale": scales[r.kf_id]}
                        for r in records
                    ],
                    "edges": [{"i": int(e[0]), "j": int(e[1]), "kind": e[2]} for e in self.graph.edges],
                },
            )
        last = self.store.last
        votes = self.tracker.keyframe_mover_votes()
        if self.cfg.use_masks and last is not None and votes is not None and votes.any():
            old = last.mask()
            last.mask_bits = pack_mask(votes if old is None else old | votes)
        mesh = None
        if self.cfg.fusion and records:
            mesh = self._final_fusion(records, T_world_kf, scales)
        metrics.update(self._metrics(traj, records, interrupted))
        self._evaluate(traj, mesh, metrics)
        if self.logger.enabled:
            with self.timer.stage("logging"):
                self.logger.log_trajectory("estimated", traj.positions)
                if self._gt is not None and self._gt_anchor is not None:
                    gt = self._gt[[rec[1] for rec in self.frames]]
                    gt = gt[np.isfinite(gt[:, 0, 0])]
                    self.logger.log_trajectory("ground_truth", (self._gt_anchor @ gt)[:, :3, 3])
                self.logger.log_graph(T_world_kf, self.graph.edges)
                if mesh is not None:
                    self.logger.log_map(mesh, final=True)
                self.logger.close()
        metrics["wall_s"]["total"] = time.perf_counter() - self.t_start
        metrics["timings"] = self.timer.summary(n)
        metrics["peak_rss_mb"] = outputs.peak_rss_mb()
        outputs.write_json(self.out / outputs.METRICS, metrics)
        return VOResult(self.out, traj, records, metrics, interrupted)

    def _final_fusion(self, records, T_world_kf, scales):
        from tqdm import tqdm

        from vo.fusion import TsdfFusion

        import open3d as o3d

        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)  # no per-file colour-clamp warnings
        self.live_fusion = None  # free the live map before building the final one
        fusion = TsdfFusion(self.fusion_cfg)
        every = max(int(self.cfg.output.fusion_every_keyframes), 1)
        chosen = records[::every]
        with self.timer.stage("fusion"):
            for rec in tqdm(chosen, desc="fusion", unit="kf", disable=not self.progress, leave=False):
                image, depth = self.store.load(rec.kf_id)
                fusion.integrate(image, depth * scales[rec.kf_id], self.K, T_world_kf[rec.kf_id], rec.mask())
            mesh = fusion.extract_mesh()
        with self.timer.stage("write"):
            if self.cfg.output.write_mesh and not o3d.io.write_triangle_mesh(str(self.out / outputs.MESH), mesh):
                raise OSError(f"{self.out / outputs.MESH}: could not write the mesh")
            if self.cfg.output.write_cloud:
                fusion.save(None, self.out / outputs.CLOUD)
        self.fusion_frames = len(chosen)
        return mesh

    def _metrics(self, traj, records, interrupted) -> dict:
        n = self.n
        loop_s = self.t_loop_end - self.t_start
        tracking_s = self.timer.tracking_ms() / 1e3
        edges = {"odometry": 0, "covisibility": 0, "loop": 0}
        for e in self.graph.edges:
            edges[e[2]] = edges.get(e[2], 0) + 1
        summary = self.timer.summary(n)
        return {
            "sequence": self.describe,
            "mode": {
                "depth": self.cfg.depth,
                "pose": self.cfg.pose,
                "aligner": self.cfg.align.method,
                "pose_graph": "sim3" if self.use_sim3 else ("se3" if self.cfg.edges.use_graph else "none (chained)"),
                "loop_closure": self.loop_enabled,
                "masks": self.cfg.use_masks,
                "size": list(self.seq.size),
                "rerun": self.rerun_mode if self.rerun_path is None else f"{self.rerun_mode} {self.rerun_path}",
            },
            "frames_total": len(self.seq),
            "frames_tracked": n - self.frames_lost,
            "frames_lost": self.frames_lost,
            "posenet_fallbacks": self.tracker.posenet_fallbacks,
            "lost_events": self.lost_events[:100],
            "keyframes": len(records),
            "keyframe_reasons": _count([r.reason for r in records]),
            "edges": edges,
            "loop_closures": dict(self.loop_stats),
            "covisibility": dict(self.covis_stats),
            "fps": n / loop_s if loop_s > 0 else 0.0,
            "fps_tracking": n / tracking_s if tracking_s > 0 else 0.0,
            "wall_s": {"loop": loop_s, "finish": None, "total": None},
            "timings_ms": summary["per_frame"],
            "fused_keyframes": getattr(self, "fusion_frames", 0),
            "mask_fraction_mean": float(np.mean(self.mask_fractions)) if self.mask_fractions else 0.0,
            "interrupted": bool(interrupted),
        }

    def _map_registration(self, traj: Trajectory, alignment) -> tuple[np.ndarray, str] | None:
        """Map frame -> ground-truth frame. SE(3): anchored at the first frame with ground truth
        (the estimate's world is its first camera, so this is exact there and drift shows as map
        error; Umeyama on a short, nearly straight path leaves the roll about it unconstrained).
        Sim(3): the trajectory's Umeyama alignment (the only source of the scale)."""
        if self.use_sim3:
            return None if alignment is None else (alignment, "Sim(3) Umeyama alignment of the trajectory")
        index = [rec[1] for rec in self.frames]
        gt = self.seq.gt_poses[np.asarray(index, dtype=np.int64)]
        i = _first_gt_index(gt)
        if i is None:
            return None
        return gt[i] @ invert_se3(traj.T_world_cam[i]), f"SE(3): estimate anchored to the ground truth at frame {index[i]}"

    def _evaluate(self, traj: Trajectory, mesh, metrics: dict) -> None:
        gt = self.seq.ground_truth
        alignment = None
        if gt is not None and len(traj) >= 3:
            from sequences.evaluation import evaluate_trajectory

            ec = self.cfg.eval
            from sequences.trajectory import read_tum_trajectory

            try:
                # the file as written (what `scvo eval trajectory.txt GT` reads), not the in-memory poses
                m = evaluate_trajectory(
                    read_tum_trajectory(self.out / outputs.TRAJECTORY),
                    gt,
                    align=ec.resolved_align(self.monocular),
                    max_diff=ec.max_diff,
                    rpe_delta=ec.rpe_delta,
                    rpe_unit=ec.rpe_unit,
                    est_name=str(self.out / outputs.TRAJECTORY),
                    gt_name=str(self.describe.get("ground_truth", {}).get("file") or "ground truth"),
                )
            except ValueError as exc:  # e.g. no pose matched: report, do not lose the run's outputs
                metrics["evaluation_error"] = str(exc)
            else:
                d = m.to_dict()
                metrics["ate"], metrics["rpe"], metrics["evaluation"] = d["ate"], d["rpe"], d
                alignment = m.alignment.matrix
                if self.cfg.output.plots:
                    from sequences.plot import plot_trajectory_evaluation

                    plot_trajectory_evaluation(m, self.out / outputs.PLOT)
        elif self.cfg.output.plots and len(traj) >= 2:
            from sequences.plot import plot_trajectories

            plot_trajectories(self.out / outputs.PLOT, traj.timestamps, traj.positions, title=f"scvo run {self.seq.name}")
        static = Path(self.seq.path) / "scene_static.ply"
        if mesh is not None and self.cfg.output.map_eval and static.is_file() and len(mesh.triangles):
            registration = self._map_registration(traj, alignment)
            if registration is not None:
                from vo.map_eval import evaluate_map

                T_gt_est, how = registration
                movers = Path(self.seq.path) / "movers.ply"
                with self.timer.stage("map_eval"):
                    mm = evaluate_map(
                        _transformed(mesh, T_gt_est),
                        static,
                        n_samples=self.cfg.output.map_eval_samples,
                        threshold=self.cfg.output.map_eval_threshold,
                        movers=movers if movers.is_file() else None,
                    )
                metrics["map"] = {**mm.as_dict(), "registration": how}
        metrics["wall_s"]["finish"] = time.perf_counter() - self.t_loop_end


def _first_gt_index(gt_poses: np.ndarray) -> int | None:
    ok = np.flatnonzero(np.isfinite(gt_poses[:, 0, 0]))
    return int(ok[0]) if len(ok) else None


def _transformed(mesh, T: np.ndarray):
    import copy

    out = copy.deepcopy(mesh)
    out.transform(np.asarray(T, dtype=np.float64))
    return out


def _count(items) -> dict:
    out: dict = {}
    for x in items:
        out[x] = out.get(x, 0) + 1
    return out


class _DeferredInterrupt:
    """SIGINT sets a flag the loop checks between frames; a second Ctrl-C interrupts at once.
    Only in the main thread (elsewhere signal handlers cannot be set; KeyboardInterrupt still works)."""

    def __init__(self):
        self.requested = False
        self._previous = None

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def install(self) -> None:
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handler)

    def uninstall(self) -> None:
        import signal

        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None


def build_predictor(cfg: VOConfig):
    """A DepthPredictor for ``cfg.net.checkpoint`` (None when the configuration needs no network)."""
    if not cfg.needs_network:
        return None
    from depth.predictor import DepthPredictor

    cfg.check()  # without a checkpoint: the "needs --checkpoint" error
    return DepthPredictor(cfg.net.checkpoint, device=cfg.net.device, threads=cfg.net.threads)


def run_vo(
    sequence,
    cfg: VOConfig | None = None,
    out_dir: str | os.PathLike = "scvo_out",
    predictor=None,
    progress: bool = True,
    rerun: tuple[str, str | None] = ("off", None),
    on_frame: Callable[[int], None] | None = None,
) -> VOResult:
    """Run the VO loop over ``sequence`` (a ``sequences.Sequence``, or a path opened at
    ``cfg.size``) and write the outputs to ``out_dir``. ``predictor``: a ``depth.DepthPredictor``
    (built from ``cfg.net.checkpoint`` when None and the configuration needs one). ``on_frame(n)``
    is called before frame n (tests use it to interrupt). Ctrl-C (KeyboardInterrupt) stops the loop
    and still writes everything; the result then has ``interrupted=True``."""
    from tqdm import tqdm

    cfg = cfg or VOConfig()
    if isinstance(sequence, (str, os.PathLike)):
        from sequences import open_sequence

        sequence = open_sequence(sequence, size=cfg.size)
    cfg = cfg.resolve(sequence.has_depth, str(sequence.path), has_network=predictor is not None)
    if cfg.max_frames is not None and cfg.max_frames < len(sequence):
        sequence = sequence[: cfg.max_frames]
    if predictor is None:
        predictor = build_predictor(cfg)
    vo = VisualOdometry(sequence, cfg, out_dir, predictor, rerun, progress)
    interrupted = False
    stop = _DeferredInterrupt()  # Ctrl-C stops at the next frame boundary (state stays consistent)
    bar = tqdm(total=len(sequence), desc="scvo run", unit="frame", disable=not progress, dynamic_ncols=True)
    frames = sequence.prefetch(threads=cfg.read_threads, ahead=4) if cfg.read_threads > 0 else iter(sequence)
    t_read = time.perf_counter()
    try:
        stop.install()
        for frame in frames:
            if stop.requested:
                raise KeyboardInterrupt
            vo.timer.add("read", 1e3 * (time.perf_counter() - t_read))
            if on_frame is not None:
                on_frame(vo.n)
            vo.process(frame)
            bar.update(1)
            if vo.n % 10 == 0:
                el = time.perf_counter() - vo.t_start
                bar.set_postfix(fps=f"{vo.n / el:.1f}", kf=len(vo.store), lost=vo.frames_lost, refresh=False)
            t_read = time.perf_counter()
    except KeyboardInterrupt:
        interrupted = True
    except BaseException:
        vo.close()  # the live trajectory.txt stays: a valid prefix
        raise
    finally:
        stop.uninstall()
        bar.close()
        if hasattr(frames, "close"):
            frames.close()
    return vo.finish(interrupted=interrupted or stop.requested)
