"""The VO loop: frames in, an optimised trajectory, a map and metrics out.

``run_vo(sequence, cfg, out_dir, predictor=None, progress=True) -> VOResult`` (``scvo run`` is a
thin wrapper). Per frame (``VisualOdometry.process``):

1. read (any ``sequences.open_sequence`` format; the Sequence resizes to the processing size, K follows);
2. initial pose: PoseNet ``T_prev_cur`` when the pose mode uses it, else constant velocity;
3. tracking against the current keyframe (``vo.tracker.Tracker``: dense direct alignment, the
   moving-object mask, tracking-quality checks); a lost frame keeps a finite pose and repeated
   losses start a new keyframe, re-anchored by a weak edge and by alignment against recent
   keyframes; a frame lost (or only "degraded", ``TrackOutcome.degraded``) right after a good one
   makes that one a keyframe ("rescue") and is tracked again against it;
4. keyframe decision (motion / overlap / inliers, ``vo.keyframes``); a new keyframe gets DepthNet
   (monocular) or the sensor depth and its edges (``vo.keyframing.KeyframeGraph``);
5. live TSDF fusion of keyframes a few keyframes late (``vo.mapping.LiveMap``, for rerun's map),
   rerun logging (``vo.live_view``).

At the end (``finish``, also after Ctrl-C): a full Levenberg-Marquardt pass, non-keyframe poses
re-expressed against their optimised keyframes, ``trajectory.txt`` rewritten atomically, the map
re-fused from every keyframe with its final pose and mask (``vo.mapping.fuse_keyframes``), then
metrics, evaluation and plots (``vo.report``) and the rerun recording. Files: ``vo.outputs``.

The tracker (``make_tracker``) is the one stage a different method can replace (e.g. a
monocular flow tracker); the loop uses only this interface of it:
``track(image, depth | None, T_prev_cur_posenet | None, timer) -> vo.tracker.TrackOutcome``,
``set_keyframe(image, depth, K, median_depth, exclude_mask, aligner=, prev_mask=)``,
``keyframe_mover_votes() -> mask | None``, ``keyframe_depth(image, depth) -> (keyframe depth, edge length factor)``, and the read-only ``consecutive_lost``,
``median_depth`` (``vo.tracker.TrackerBase`` holds what both trackers share).
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import os
import time
from collections.abc import Collection
from typing import Callable

import numpy as np

from scvo_base.config import save_config
from sequences.trajectory import Trajectory, TumTrajectoryWriter, write_tum_trajectory
from vo import outputs, report
from vo.config import VOConfig, resolve
from vo.interrupt import DeferredInterrupt
from vo.keyframes import keyframe_reason
from vo.keyframing import KeyframeGraph, NewKeyframe
from vo.live_view import LiveView
from vo.mapping import LiveMap, fuse_keyframes, write_map
from vo.pose_graph import blend_between_keyframes, reexpress_non_keyframes
from vo.rerun_log import RerunLogger
from vo.state import FrameRecord, PreviousFrame, RunStats, VOResult
from vo.timing import StageTimer
from vo.tracker import Tracker


def make_tracker(cfg: VOConfig, predictor=None):
    """The frame tracker the loop uses (interface: module docstring). ``cfg``: the stage
    configuration (``vo.config.resolve``). Direct alignment against the keyframe (``vo.tracker``);
    pose "flow": flow + essential matrix / PnP with DepthNet scale (``vo.mono.FlowTracker``)."""
    if cfg.pose == "flow":
        from vo.mono.tracker import FlowTracker

        return FlowTracker(cfg)
    return Tracker(cfg)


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
        user_set: Collection[str] | None = None,
        overwrite: bool = False,
    ):
        check_intrinsics(sequence, cfg.accept_guessed_intrinsics)
        cfg = resolve_for(sequence, cfg, predictor, user_set)
        if cfg.needs_network and predictor is None:
            raise ValueError("this configuration needs a DepthPredictor (monocular mode needs --checkpoint)")
        if cfg.needs_network and cfg.pose in ("posenet", "both") and not getattr(predictor, "has_pose", False):
            raise ValueError(f"pose '{cfg.pose}' needs a checkpoint with a PoseNet")
        self.seq = sequence
        self.cfg = cfg
        self.predictor = predictor
        self.progress = progress
        self.rerun = rerun
        self.out = outputs.prepare_out_dir(out_dir, overwrite)  # refuses an earlier run's outputs
        self.timer = StageTimer()
        self.monocular = cfg.monocular

        self.tracker = make_tracker(cfg, predictor)
        self.logger = RerunLogger(rerun[0], rerun[1], cfg=cfg.rerun)
        self.mono_log = None  # pose "flow": per-frame model / scale, mask overlays (vo.mono.recorder)
        if cfg.pose == "flow":
            from vo.mono.recorder import MonoRecorder

            self.mono_log = MonoRecorder(self.out, len(sequence), cfg.mono.overlay_frames, self.logger)
        self.keyframes = KeyframeGraph(sequence, cfg, self.timer, self.logger)
        self.view = LiveView(self.logger, sequence, self.timer)
        live = cfg.output.live_fusion
        self.live_map: LiveMap | None = None
        if cfg.fusion and (live == "on" or (live == "auto" and self.logger.enabled)):
            self.live_map = LiveMap(cfg.tsdf, cfg.output.live_delay_keyframes, self.timer, self.logger)

        with outputs.atomic_output(self.out / outputs.CONFIG) as tmp:
            save_config(cfg, tmp)  # exactly the configuration that runs
        try:
            self.traj_writer = TumTrajectoryWriter(
                self.out / outputs.TRAJECTORY, header=f"scvo run {sequence.name}: live (pre-optimisation) poses",
                flush_interval_s=cfg.output.trajectory_flush_s,
            )
        except OSError as exc:
            raise outputs.OutputWriteError(f"{self.out / outputs.TRAJECTORY}: {outputs.describe_os_error(exc)}") from None
        self.frames: list[FrameRecord] = []
        self._span_records: dict[int, int] = {}  # TrackOutcome.span_id -> index in self.frames (current span)
        self.stats = RunStats()
        self.prev: PreviousFrame | None = None
        self.kf_id: int | None = None  # current keyframe
        self.frames_since_kf = 0
        self.K: np.ndarray | None = None
        self.describe = sequence.describe()
        self.fused_keyframes = 0
        self.t_start = time.perf_counter()
        self.t_loop_end: float | None = None
        self.n = 0  # frames processed

    @property
    def store(self):
        return self.keyframes.store

    @property
    def graph(self):
        return self.keyframes.graph

    @property
    def frames_lost(self) -> int:
        return self.stats.frames_lost

    # --- keyframes ---------------------------------------------------------------------------------

    def _keyframe_depth(self, frame, depth_sensor):
        """(depth, network descriptor) for a new keyframe; None when the frame cannot be one."""
        if self.monocular:
            with self.timer.stage("depthnet"):
                p = self.predictor.predict(frame.image, frame.K, descriptor=self.cfg.descriptor.kind == "network")
            return p.depth[0], (None if p.descriptor is None else p.descriptor[0])
        if depth_sensor is None or float((depth_sensor > 0).mean()) < self.cfg.tracker.min_keyframe_depth_ratio:
            return None
        return depth_sensor, None

    def _make_keyframe(self, frame, depth_sensor, T_prev_new, reason: str, result, mask_cur, prev_mask=None) -> bool:
        """Turn ``frame`` into a keyframe and track against it. False when it cannot be one (no depth).
        ``prev_mask``: set for a rescue keyframe (the mask of the frame that becomes the keyframe)."""
        got = self._keyframe_depth(frame, depth_sensor)
        if got is None:
            return False
        depth, net_desc = got
        if self.monocular:  # network depth as the tracker calibrated it (vo.mono.depth_calibration, scale)
            depth, c_edge = self.tracker.keyframe_depth(frame.image, depth)
            if c_edge != 1.0:
                T_prev_new = T_prev_new.copy()
                T_prev_new[:3, 3] *= c_edge
            self._close_span(frame.image)
        kf: NewKeyframe = self.keyframes.add(
            frame, depth, T_prev_new, reason, result, mask_cur, self.tracker.keyframe_mover_votes(), net_desc, self.n
        )
        rec = kf.record
        kw = {} if reason != "rescue" else {"prev_mask": prev_mask}
        self.tracker.set_keyframe(kf.image, kf.depth, frame.K, rec.median_depth, kf.mask, aligner=kf.aligner, kf_id=rec.kf_id, **kw)
        self.kf_id = rec.kf_id
        self.frames_since_kf = 0
        if self.logger.enabled:
            with self.timer.stage("logging"):
                self.logger.log_graph(self.graph.all_poses(), self.graph.edges)
        if self.live_map is not None:
            self.live_map.keyframe_added(rec.kf_id, self.keyframes)
        return True

    def _close_span(self, image) -> None:
        """The frames tracked against the current keyframe get the step lengths the tracker makes
        consistent with the frame ``image`` that ends the span (``span_step_factors``)."""
        for span_id, c in self.tracker.span_step_factors(image).items():
            i = self._span_records.get(span_id)
            if i is not None and self.frames[i].kf_id == self.kf_id:
                self.frames[i].T_kf_frame[:3, 3] *= c
                if self.mono_log is not None:
                    self.mono_log.span_factor(i, c)  # self.frames[i] is the i-th frame processed
        self._span_records = {}

    def _rescue_keyframe(self) -> bool:
        """The current frame was lost but the previous one tracked: make the previous frame a
        keyframe (its alignment is still good) so the current frame can be tracked against a view
        closer to it. Returns whether a keyframe was made."""
        p = self.prev
        if p is None or p.status != "ok" or p.kf_id != self.kf_id or p.result is None:
            return False
        if np.allclose(p.T_kf, np.eye(4)):  # the previous frame is the keyframe already
            return False
        if not self._make_keyframe(p.frame, p.depth, p.T_kf, "rescue", p.result, p.mask, prev_mask=p.mask):
            return False
        last = self.frames[-1]
        last.kf_id, last.T_kf_frame = self.kf_id, np.eye(4)  # its record: the keyframe itself
        self.logger.log_event(
            f"tracking failed at frame {self.n}: previous frame {last.index} became keyframe {self.kf_id}", level="WARN"
        )
        return True

    # --- per frame ---------------------------------------------------------------------------------

    def process(self, frame) -> None:
        n = self.n
        image = frame.image
        depth_sensor = frame.depth if not self.monocular else None
        if self.K is None:
            self.K = np.asarray(frame.K, dtype=np.float64)
        status = "ok"
        result = None
        span_id = -1
        if self.kf_id is None:
            if not self._make_keyframe(frame, depth_sensor, np.eye(4), "first", None, None):
                raise ValueError(f"{frame.path}: the first frame has too little valid depth to start tracking")
            T_kf_cur, mask_cur = np.eye(4), None
        else:
            T_prev_cur_pn = None
            if self.predictor is not None and self.cfg.pose in ("posenet", "both"):
                with self.timer.stage("posenet"):
                    T_prev_cur_pn = self.predictor.predict_pose(image, self.prev.frame.image)
            elif self.cfg.pose == "flow" and getattr(self.predictor, "has_pose", False):
                T_prev_cur_pn = self._posenet_on_demand(image, self.prev.frame.image)  # a fallback only
            outcome = self.tracker.track(image, depth_sensor, T_prev_cur_pn, timer=self.timer)
            self.frames_since_kf += 1
            if (outcome.lost or outcome.degraded) and self._rescue_keyframe():
                # the previous frame is the keyframe now: track against it
                outcome = self.tracker.track(image, depth_sensor, T_prev_cur_pn, timer=self.timer)
                self.frames_since_kf = 1
            T_kf_cur, mask_cur, result = outcome.T_kf_cur, outcome.mask_cur, outcome.result
            span_id = outcome.span_id
            if self.mono_log is not None:
                self.mono_log.frame(n, frame, outcome, self.tracker.kf_image)
            reason = self._keyframe_reason(outcome, n)
            if outcome.lost:
                status = "lost"
            elif outcome.status == "posenet":
                status = "posenet"
                if self.cfg.pose != "posenet":
                    self.stats.posenet_fallbacks += 1
            if reason is not None and self._make_keyframe(frame, depth_sensor, T_kf_cur, reason, result, mask_cur):
                if reason == "lost":
                    self.logger.log_event(f"new keyframe {self.kf_id} after tracking loss (frame {n})", level="WARN")
                T_kf_cur = np.eye(4)
        self._record(frame, T_kf_cur, status, mask_cur)
        if span_id >= 0 and self.frames_since_kf > 0:  # 0: the frame became the keyframe and ends no span
            self._span_records[span_id] = len(self.frames) - 1
        self.prev = PreviousFrame(frame, depth_sensor, T_kf_cur, self.kf_id, status, result, mask_cur)
        self.n += 1

    def _posenet_on_demand(self, image, prev_image):
        """PoseNet's T_prev_cur, computed when the tracker calls it (once per frame at most)."""
        memo: list = []

        def pose():
            if not memo:
                with self.timer.stage("posenet"):
                    memo.append(self.predictor.predict_pose(image, prev_image))
            return memo[0]

        return pose

    def _keyframe_reason(self, outcome, n: int) -> str | None:
        """Why the tracked frame becomes a keyframe (None: it does not); counts a lost frame."""
        kc, median = self.cfg.keyframes, self.tracker.median_depth
        if outcome.lost:
            result = outcome.result
            self.stats.frames_lost += 1
            why = result.reason if result is not None else "no alignment"
            self.stats.lost_events.append({"frame": n, "reason": why})
            self.logger.log_event(f"tracking lost at frame {n} ({why})", level="WARN")
            return "lost" if self.tracker.consecutive_lost >= self.cfg.tracker.lost_frames_before_new_keyframe else None
        if outcome.status == "posenet":
            return keyframe_reason(outcome.T_kf_cur, None, None, self.frames_since_kf, median, kc)
        r = outcome.result
        inl = r.inlier_ratio if r.method == "direct" else None
        reason = keyframe_reason(outcome.T_kf_cur, r.valid_ratio, inl, self.frames_since_kf, median, kc)
        if reason is None and outcome.keyframe_hint is not None and self.frames_since_kf >= kc.min_frames:
            reason = outcome.keyframe_hint  # the tracker's own criterion (flow: E's inliers)
        return reason

    def _record(self, frame, T_kf_cur: np.ndarray, status: str, mask_cur) -> None:
        kf = self.kf_id
        T_world_cur = self.keyframes.world_pose(kf, T_kf_cur)
        self.frames.append(FrameRecord(float(frame.timestamp), int(frame.index), kf, T_kf_cur.copy(), status))
        if mask_cur is not None:
            self.stats.mask_fractions.append(float(mask_cur.mean()))
        with self.timer.stage("write"):
            self.traj_writer.write(frame.timestamp, T_world_cur)
        depth = None
        if self.view.enabled:
            depth = frame.depth
            if self.monocular:  # network depth exists at keyframes only
                last = self.store.last
                depth = self.store.full(last.kf_id).depth if last is not None and last.frame_index == frame.index else None
        self.view.frame(self.n, frame, T_world_cur, depth, mask_cur)

    # --- end of run --------------------------------------------------------------------------------

    def close(self) -> None:
        """Release files and the viewer connection without writing results (after an error)."""
        with contextlib.suppress(OSError):  # e.g. the disk is full: the error being raised says so
            self.traj_writer.close()
        self.logger.close()

    def finish(self, interrupted: bool = False, signal_name: str | None = None) -> VOResult:
        """Optimise, re-fuse, evaluate and write every output (also after an interrupt:
        ``signal_name`` the signal that stopped the loop). A failed write (a full disk) leaves no
        partial file and raises one ``outputs.OutputWriteError``; metrics.json, written last, is
        then absent."""
        try:
            return self._finish(interrupted, signal_name)
        except OSError as exc:
            self.close()
            outputs.remove_partials(self.out)
            if isinstance(exc, outputs.OutputWriteError):
                raise
            raise outputs.OutputWriteError(f"{self.out}: {outputs.describe_os_error(exc)}") from exc

    def _finish(self, interrupted: bool, signal_name: str | None) -> VOResult:
        self.t_loop_end = time.perf_counter()
        self.traj_writer.close()
        n = self.n = len(self.frames)  # frames fully recorded
        metrics: dict = {"interrupted": bool(interrupted), "frames": n}
        if interrupted:
            metrics["interrupted_by"] = signal_name
        if n == 0:
            outputs.write_json(self.out / outputs.METRICS, {**metrics, "frames_tracked": 0, "fps": 0.0, "timings_ms": {}})
            self.logger.close()
            return VOResult(self.out, Trajectory(np.zeros(0), np.zeros((0, 4, 4))), [], metrics, interrupted, signal_name)

        with self.timer.stage("final_optimization"):
            self.graph.optimize_full()
            T_world_kf = self.graph.all_poses()
            scales = self.graph.all_scales()
            refs = {i: (rec.kf_id, rec.T_kf_frame) for i, rec in enumerate(self.frames)}
            sim3 = scales if self.keyframes.use_sim3 else None
            kf_index = {k: rec.frame_index for k, rec in self.store.records.items()}  # sequence indices
            frame_index = {i: rec.index for i, rec in enumerate(self.frames)}
            if self.cfg.graph.blend_frames:
                world = blend_between_keyframes(refs, frame_index, kf_index, T_world_kf, self.graph.odometry, sim3)
            else:
                world = reexpress_non_keyframes(refs, T_world_kf, sim3)
        bundle = None
        if getattr(self.tracker, "tracks", None) is not None:  # monocular flow tracker: bundle adjustment
            world, T_world_kf, bundle = self._bundle_adjust(refs, world, T_world_kf, scales, frame_index, kf_index)
        traj = Trajectory(np.asarray([rec.timestamp for rec in self.frames]), np.stack([world[i] for i in range(n)]))
        records = list(self.store.records.values())
        with self.timer.stage("write"):
            with outputs.atomic_output(self.out / outputs.TRAJECTORY) as tmp:
                write_tum_trajectory(tmp, traj, header=f"scvo run {self.seq.name}: optimised poses")
            report.write_keyframes_and_graph(
                self.out, self.seq.name, records, T_world_kf, scales, self.graph.edges, self.keyframes.use_sim3
            )
        last = self.store.last
        if self.cfg.use_masks and last is not None:
            self.keyframes.add_mover_votes(last, self.tracker.keyframe_mover_votes())
        mesh = None
        if self.cfg.fusion and records:
            self.live_map = None  # free the live map before building the final one
            with self.timer.stage("fusion"):
                mesh, fusion, self.fused_keyframes = fuse_keyframes(
                    records, T_world_kf, scales, self.K, self.store.load, self.cfg.tsdf,
                    every=self.cfg.output.fusion_every_keyframes, progress=self.progress,
                )
            with self.timer.stage("write"):
                write_map(self.out, mesh, fusion, self.cfg.output)
                if self.cfg.output.write_mesh and self.cfg.output.plots and len(mesh.triangles):
                    from vo.mesh_render import write_mesh_png

                    write_mesh_png(self.out, K=self.K, image_size=self.seq.size)
        metrics.update(self._metrics(records, interrupted))
        if self.mono_log is not None:
            metrics["mono"] = self.mono_log.summary()
            if bundle is not None:
                metrics["mono"]["bundle_adjustment"] = bundle.record()
        frame_indices = [rec.index for rec in self.frames]
        report.evaluate_run(self.out, self.seq, traj, frame_indices, mesh, self.cfg, metrics, self.describe, self.timer)
        metrics["wall_s"]["finish"] = time.perf_counter() - self.t_loop_end
        self.view.final(traj.positions, frame_indices, T_world_kf, self.graph.edges, mesh)
        report.finish_timing(metrics, self.timer, n, self.t_start)
        outputs.write_json(self.out / outputs.METRICS, metrics)
        return VOResult(self.out, traj, records, metrics, interrupted, signal_name)

    def _bundle_adjust(self, refs, world, T_world_kf, scales, frame_index, kf_index):
        """(frame poses, keyframe poses, ``BundleResult``) after ``vo.mono.bundle``: the keyframes
        refined, the frames between them following (``spread_corrections``)."""
        from vo.mono.bundle import bundle_adjust, spread_corrections

        sim3 = scales if self.keyframes.use_sim3 else None
        with self.timer.stage("bundle_adjustment"):
            bundle = bundle_adjust(self.tracker.tracks.table(), T_world_kf, sim3, self.K, self.cfg.mono.bundle)
            if not bundle.applied:
                return world, T_world_kf, bundle
            attached = reexpress_non_keyframes(refs, bundle.T_world_kf, sim3)
            world = spread_corrections(refs, frame_index, kf_index, attached, world, T_world_kf, bundle.T_world_kf)
        return world, bundle.T_world_kf, bundle

    def _metrics(self, records, interrupted: bool) -> dict:
        return report.run_metrics(
            cfg=self.cfg,
            sequence=self.seq,
            describe=self.describe,
            rerun=self.rerun,
            frames=self.n,
            stats=dataclasses.replace(self.stats, loops=self.keyframes.loop_stats, covisibility=self.keyframes.covis_stats),
            keyframes=records,
            edges=self.graph.edges,
            fused_keyframes=self.fused_keyframes,
            timer=self.timer,
            loop_s=self.t_loop_end - self.t_start,
            loop_closure=self.keyframes.loop_enabled,
            interrupted=interrupted,
        )


def resolve_for(sequence, cfg: VOConfig, predictor=None, user_set: Collection[str] | None = None) -> VOConfig:
    """``vo.config.resolve`` for this sequence and predictor (its depth range in monocular mode)."""
    mc = getattr(predictor, "model_config", None)
    return resolve(
        cfg,
        has_sensor_depth=sequence.has_depth,
        has_network=predictor is not None,
        network_depth_range=None if mc is None else (mc.min_depth, mc.max_depth),
        user_set=user_set,
        where=str(sequence.path),
    )


def wants_network_depth(cfg: VOConfig) -> bool:
    """Will this configuration run monocular (DepthNet depth)? The auto-depth rule: depth "net"
    when a checkpoint is given, else the sensor's (``vo.config.resolve``)."""
    return cfg.depth == "net" or (cfg.depth == "auto" and cfg.net.checkpoint is not None)


def open_for_vo(path: str | os.PathLike, cfg: VOConfig, **options):
    """The sequence at ``path`` opened as the VO needs it: at ``cfg.size``, without reading depth in
    monocular mode (the sensor's depth, if any, is not used), and refused when its intrinsics are
    only guessed (``check_intrinsics``). ``options``: more ``sequences.open_sequence`` arguments."""
    import warnings

    from sequences import GuessWarning, open_sequence

    options["size"] = tuple(cfg.size)
    if wants_network_depth(cfg):
        options.setdefault("load_depth", False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GuessWarning)  # refused or accepted explicitly below
        seq = open_sequence(path, **options)
    check_intrinsics(seq, cfg.accept_guessed_intrinsics)
    return seq


def check_intrinsics(sequence, accept_guessed: bool = False) -> None:
    """A ValueError when the sequence states no intrinsics unless ``accept_guessed``
    (``VOConfig.accept_guessed_intrinsics``); the rule is ``sequences.intrinsics.require_stated_intrinsics``."""
    from sequences.intrinsics import require_stated_intrinsics

    require_stated_intrinsics(sequence, accept_guessed, "the VO")


def build_predictor(cfg: VOConfig, sequence=None):
    """A DepthPredictor for ``cfg.net.checkpoint`` (None when the configuration needs no network).
    ``sequence`` gives the calibration frames of ``cfg.net.precision='int8'``."""
    if not cfg.needs_network:
        return None
    from depth.predictor import DepthPredictor

    cfg.check()  # without a checkpoint: the "needs --checkpoint" error
    net = cfg.net
    calibration = None
    if net.precision == "int8":
        if sequence is None:
            raise ValueError("net.precision='int8' calibrates on the sequence's frames: pass the sequence")
        if net.calibration_frames < 2:
            raise ValueError(f"net.calibration_frames must be >= 2, got {net.calibration_frames}")
        calibration = sequence.spread_images(net.calibration_frames)
    return DepthPredictor(net.checkpoint, device=net.device, threads=net.threads, backend=net.backend,
                          precision=net.precision, calibration=calibration)


def run_vo(
    sequence,
    cfg: VOConfig | None = None,
    out_dir: str | os.PathLike = "scvo_out",
    predictor=None,
    progress: bool = True,
    rerun: tuple[str, str | None] = ("off", None),
    on_frame: Callable[[int], None] | None = None,
    user_set: Collection[str] | None = None,
    overwrite: bool = False,
) -> VOResult:
    """Run the VO loop over ``sequence`` (a ``sequences.Sequence``, or a path opened with
    ``open_for_vo``) and write the outputs to ``out_dir``; what ``scvo run`` does. ``predictor``: a
    ``depth.DepthPredictor`` (built from ``cfg.net.checkpoint`` when None and the configuration
    needs one, before anything is written). ``user_set``: the config keys the user set
    (``vo.config.resolve``). ``out_dir`` holding an earlier run's outputs is refused unless
    ``overwrite`` (they are then removed first). ``on_frame(n)`` is called before frame n (tests use
    it to interrupt). Ctrl-C or SIGTERM (or a KeyboardInterrupt) stops the loop at the next frame
    and still writes everything; the result then has ``interrupted=True`` (``signal``: which)."""
    from tqdm import tqdm

    cfg = cfg or VOConfig()
    if isinstance(sequence, (str, os.PathLike)):
        sequence = open_for_vo(sequence, cfg)
    check_intrinsics(sequence, cfg.accept_guessed_intrinsics)
    cfg = resolve_for(sequence, cfg, predictor, user_set)
    outputs.check_out_dir(out_dir, overwrite)  # before anything is loaded or written
    if cfg.max_frames is not None and cfg.max_frames < len(sequence):
        sequence = sequence[: cfg.max_frames]
    if predictor is None:
        predictor = build_predictor(cfg, sequence)
    vo = VisualOdometry(sequence, cfg, out_dir, predictor, rerun, progress, user_set=user_set, overwrite=overwrite)
    interrupted = False
    stop = DeferredInterrupt()  # Ctrl-C / SIGTERM stop at the next frame boundary (state stays consistent)
    bar = tqdm(total=len(sequence), desc="scvo run", unit="frame", disable=not progress, dynamic_ncols=True)
    frames = sequence.prefetch(threads=cfg.read_threads, ahead=4) if cfg.read_threads > 0 else iter(sequence)
    t_read = time.perf_counter()
    stop.install()
    try:
        try:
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
        except OSError as exc:
            vo.close()  # the live trajectory.txt stays: a valid prefix
            if exc.errno == errno.ENOSPC:
                raise outputs.OutputWriteError(
                    f"{vo.out}: no space left on device (trajectory.txt holds the frames tracked before)"
                ) from None
            raise
        except BaseException:
            vo.close()  # the live trajectory.txt stays: a valid prefix
            raise
        finally:
            bar.close()
            if hasattr(frames, "close"):
                frames.close()
        # A first signal while the outputs are written is deferred (they complete); a second one
        # aborts, leaving no partial file (vo.outputs.atomic_output).
        interrupted = interrupted or stop.requested
        return vo.finish(interrupted=interrupted, signal_name=stop.signal_name if interrupted else None)
    finally:
        stop.uninstall()
