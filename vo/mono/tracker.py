"""``FlowTracker``: monocular tracking with geometry for rotation and direction, DepthNet for scale.

DF-VO's recipe (Zhan et al., ICRA 2020) inside scvo's keyframe loop. Per frame, against the
current keyframe (which has DepthNet depth):

1. correspondences: DIS flow chained frame to frame from the keyframe, forward-backward checked,
   sampled on a grid of keyframe pixels with depth, the keyframe's known movers left out
   (``vo.mono.correspondences``);
2. motion, chosen by the criterion of ``MotionConfig`` (recorded per frame as ``model``):
   ``essential`` (5-point RANSAC + recoverPose, the step's length from the DepthNet depth of the
   triangulated inliers, ``vo.mono.scale``) when the rotation-compensated parallax and the inlier
   ratio suffice and the depth gives a scale; with less parallax ``rotation_pnp`` (E's rotation,
   the translation from the keyframe depth); else ``pnp`` (PnP-RANSAC on the keyframe's depth, kept
   when its rotation agrees with the translation-free rotation of the bearings, else that rotation
   with the translation from the depth, again ``rotation_pnp``); else ``posenet`` (PoseNet's frame-to-frame pose, computed only then), else
   ``constant_velocity`` (the frame counts as lost);
3. movers: keyframe pixels whose flow disagrees with the rigid flow of that pose
   (``vo.mono.movers``); when they grew, the motion is estimated once more without them; they vote
   for the keyframe's mover mask (what its fusion leaves out) and are carried into the current
   frame (``mask_cur``);
4. optionally (``MonoConfig.refine``) the dense direct aligner refines the pose, photometric only.

Keyframes: each joins ``tracks`` (``vo.mono.tracks``; points carried from the previous keyframe by
the flow that tracked it), which the loop bundle-adjusts at the end of the run (``vo.mono.bundle``).

Spans: when a frame becomes the next keyframe, ``span_step_factors`` gives the loop a factor for
each essential-matrix frame tracked before it against the same keyframe, which makes its step
length consistent with the new keyframe's through the keyframe points both triangulated
(``scale.span_step_factors``; ``ScaleConfig.span_consistent``). The loop applies them to its frame
records, so they reach the final trajectory; the keyframe edges are not touched.

Keyframe depth: the loop passes each new keyframe's DepthNet depth through ``keyframe_depth``,
which linearises it with the run's depth exponent (``vo.mono.depth_calibration``: a weakly trained
DepthNet compresses depth, and the essential-matrix frames' triangulations measure by how much).

The interface is ``vo.tracker.Tracker``'s (``set_keyframe``, ``track``, ``keyframe_mover_votes``,
``consecutive_lost``, ``median_depth``), so the VO loop can use either.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from vo.align import make_aligner
from vo.align.direct import warm_up
from vo.align.result import AlignResult, failed_result, invert_se3, pose_error
from vo.config import VOConfig
from vo.edges import sigma_information
from vo.mono.config import MonoConfig
from vo.mono.depth_calibration import DepthExponent, inverse_depth_unit_baseline
from vo.mono.correspondences import FlowChain, Matches, refine_klt, sample_matches
from vo.mono.motion import MotionEstimate, essential_motion, pnp_motion, rotation_from_bearings, to_T, translation_given_rotation
from vo.mono.movers import carry_mask, clean_mask, flow_disagreement
from vo.mono.scale import SpanFrame, keyframe_depth_correction, scale_and_depths, span_step_factors
from vo.mono.tracks import KeyframeTracks
from vo.tracker import TrackerBase, TrackOutcome, _maybe

MODELS = ("essential", "rotation_pnp", "pnp", "posenet", "constant_velocity", "refined")


@dataclass
class FlowTrackOutcome(TrackOutcome):
    model: str = ""  # "essential" | "rotation_pnp" (E's R, t from depth) | "pnp" | "posenet" | "constant_velocity"
    scale: float = float("nan")  # |t_kf_cur| in keyframe depth units (essential: the depth/triangulation ratio)
    scale_spread: float = float("nan")  # MAD of log(depth / triangulated depth) (essential only)
    parallax_px: float = float("nan")
    inlier_ratio: float = float("nan")
    matches: int = 0
    refined: bool = False
    depth_exponent: float = 1.0  # the exponent the keyframe's network depth was linearised with
    mask_kf: np.ndarray | None = field(default=None, repr=False)  # flow movers in keyframe pixels
    flow: np.ndarray | None = field(default=None, repr=False)  # keyframe -> current frame

    def record(self) -> dict:
        """Scalars for metrics.json / rerun."""
        f = lambda x: None if not math.isfinite(x) else round(float(x), 5)  # noqa: E731
        return {
            "model": self.model,
            "status": self.status,
            "scale": f(self.scale),
            "scale_spread": f(self.scale_spread),
            "parallax_px": f(self.parallax_px),
            "inlier_ratio": f(self.inlier_ratio),
            "matches": int(self.matches),
            "refined": bool(self.refined),
            "depth_exponent": round(float(self.depth_exponent), 4),
            "mask_fraction": None if self.mask_cur is None else round(float(self.mask_cur.mean()), 5),
        }


@dataclass
class _Choice:
    model: str
    T_cur_kf: np.ndarray
    est: MotionEstimate
    scale: float = float("nan")
    spread: float = float("nan")
    parallax: float = float("nan")
    span: SpanFrame | None = None  # an essential-matrix frame's points, for the span's step lengths


@dataclass
class _Tracked:
    """A geometrically tracked frame (one of the last two may become the next keyframe)."""

    image: np.ndarray
    inliers: Matches
    T_cur_kf: np.ndarray
    triangulated: bool  # essential matrix (depth from the two views) vs PnP (depth from the keyframe)
    flow: np.ndarray | None = None  # dense flow keyframe -> this frame, and where it is valid (for the tracks)
    valid: np.ndarray | None = None
    span_id: int = -1  # its entry in FlowTracker._span (essential-matrix frames)


class FlowTracker(TrackerBase):
    """Frame-to-keyframe tracking from flow (see the module docstring)."""

    def __init__(self, cfg: VOConfig, mono: MonoConfig | None = None):
        super().__init__(cfg)
        self.mono = mono or cfg.mono
        self.chain = FlowChain(self.mono.flow)
        # the last two geometrically tracked frames: one of them may become the next keyframe
        # (a rescue makes the one before the last)
        self._geometry: list[_Tracked] = []
        self.calibration = DepthExponent(self.mono.calibration)
        self._span: dict[int, SpanFrame] = {}  # the span's essential-matrix frames by span_id
        self._span_counter = 0
        self.kf_exponent = 1.0  # the depth exponent the current keyframe's depth was linearised with
        self._next_exponent = 1.0
        # points followed over keyframes for the final bundle adjustment (vo.mono.bundle)
        self.tracks = KeyframeTracks(self.mono.bundle.tracks) if self.mono.bundle.enabled else None
        if self.mono.refine and cfg.align.method == "direct":
            warm_up(cfg.align.direct)  # the refinement's kernels compiled / loaded before the first frame

    # --- keyframes ------------------------------------------------------------------------------

    def set_keyframe(self, image, depth, K, median_depth, exclude_mask=None, T_newkf_prev=None, aligner=None, prev_mask=None,
                     kf_id=None) -> None:
        """Track against a new keyframe (``image`` with its DepthNet ``depth``) from now on (the
        flow chain restarts at it). ``prev_mask`` is accepted for ``Tracker``'s interface; movers
        are judged in keyframe pixels here. A new keyframe ends a tracking loss. ``kf_id``: its
        pose-graph id; given, the keyframe joins ``tracks`` (carried from the previous keyframe
        by the flow that tracked ``image``, when it was tracked geometrically)."""
        link = None  # (flow old keyframe -> image, valid, old keyframe's movers), read before the state resets
        if kf_id is not None and self.tracks is not None:
            g = next((g for g in self._geometry if g.image is image), None)
            if g is not None:
                link = (g.flow, g.valid, self._exclude())
        if aligner is None and self.mono.refine:
            aligner = make_aligner(self.cfg.align)
            aligner.set_keyframe(image, depth, K, exclude_mask)
        if aligner is not None:
            self.aligner = aligner
        self.kf_image = image
        self.kf_depth = np.asarray(depth, np.float32)
        self.kf_exclude = None if exclude_mask is None else np.asarray(exclude_mask, bool)
        self.K = np.asarray(K, np.float64)
        self.median_depth = float(median_depth)
        self.T_kf_prev = np.eye(4) if T_newkf_prev is None else np.asarray(T_newkf_prev, np.float64)
        # set by keyframe_depth for the depth it returned (a depth given without it is taken as raw)
        self.kf_exponent, self._next_exponent = self._next_exponent, 1.0
        self.kf_votes = None
        self.kf_checks = 0
        self.consecutive_lost = 0
        self._geometry = []
        self._span = {}
        self.chain.reset(image)
        if kf_id is not None and self.tracks is not None:
            flow, valid, prev_exclude = link if link is not None else (None, None, None)
            self.tracks.add_keyframe(int(kf_id), self.chain.kf_gray, self.kf_depth, self.kf_exclude, flow, valid, prev_exclude)

    def keyframe_depth(self, image, depth) -> tuple[np.ndarray, float]:
        """(the depth the next keyframe ``image`` keeps, a factor for the length of the edge to it).

        The DepthNet ``depth`` is first linearised with the run's depth exponent
        (``vo.mono.depth_calibration``, ``MonoConfig.calibration``). Then, with c = the factor that
        brings it into the current keyframe's units through the matches that tracked ``image``
        (``scale.keyframe_depth_correction``): the depth gets c ** ``keyframe_scale_memory``
        (scale propagation), the edge c ** -``edge_length_blend`` (the edge's length taken
        between the two keyframes' depths, in log space, without propagating)."""
        p = self.calibration.exponent
        depth = self.calibration.linearise(depth, p)
        self._next_exponent = p
        a, b = self.mono.keyframe_scale_memory, self.mono.edge_length_blend
        c_depth = c_edge = 1.0
        g = next((g for g in self._geometry if g.image is image), None)
        if (a > 0 or b > 0) and g is not None:
            m = g.inliers
            est = keyframe_depth_correction(m.pts_kf, m.pts_cur, m.depth_kf, g.T_cur_kf, np.asarray(depth), self.K, self.mono.scale,
                                            g.triangulated)
            if est.valid:
                c_depth, c_edge = float(est.scale**a), float(est.scale ** (-b))
        if c_depth != 1.0:
            depth = depth * np.float32(c_depth)
        return depth, c_edge

    def span_step_factors(self, image) -> dict[int, float]:
        """{span_id: factor} for the translations of this span's essential-matrix frames before
        ``image``, the frame that becomes the next keyframe (``scale.span_step_factors``;
        ``ScaleConfig.span_consistent``). Empty when ``image`` was not tracked by the essential
        matrix (its length is then not from the same triangulations)."""
        g = next((g for g in self._geometry if g.image is image), None)
        if g is None or g.span_id not in self._span:
            return {}
        final = self._span[g.span_id]
        earlier = [(k, f) for k, f in self._span.items() if k < g.span_id]
        factors = span_step_factors(final, [f for _, f in earlier], self.mono.scale.min_points)
        return {k: c for (k, _), c in zip(earlier, factors) if c is not None}

    def _exclude(self) -> np.ndarray | None:
        votes = self.keyframe_mover_votes()
        if self.kf_exclude is None:
            return votes
        return self.kf_exclude if votes is None else (self.kf_exclude | votes)

    # --- motion ---------------------------------------------------------------------------------

    def _plausible(self, T_kf_cur: np.ndarray) -> bool:
        c = self.cfg.tracker
        dt, dr = pose_error(invert_se3(self.T_kf_prev) @ T_kf_cur, np.eye(4))
        return bool(np.all(np.isfinite(T_kf_cur))) and dt <= c.max_frame_translation_ratio * self.median_depth and dr <= c.max_frame_rotation_deg

    def _pnp(self, m: Matches) -> _Choice | None:
        p = pnp_motion(m.pts_kf, m.depth_kf, m.pts_cur, self.K, self.mono.motion)
        if p is None or p.inlier_ratio < self.mono.motion.min_pnp_inlier_ratio:
            return None
        if not self._plausible(invert_se3(p.T_cur_kf)):
            return None
        R_b = rotation_from_bearings(m.pts_kf[p.inliers], m.pts_cur[p.inliers], self.K)
        _, dr = pose_error(to_T(p.T_cur_kf[:3, :3], np.zeros(3)), to_T(R_b, np.zeros(3)))
        if dr <= self.mono.motion.max_pnp_rotation_disagreement_deg:
            return _Choice("pnp", p.T_cur_kf, p, float(np.linalg.norm(p.T_cur_kf[:3, 3])))
        r = translation_given_rotation(m.pts_kf, m.depth_kf, m.pts_cur, R_b, self.K, self.mono.motion)
        if r is not None and r.inlier_ratio >= self.mono.motion.min_rotation_pnp_inlier_ratio and self._plausible(invert_se3(r.T_cur_kf)):
            return _Choice("rotation_pnp", r.T_cur_kf, r, float(np.linalg.norm(r.T_cur_kf[:3, 3])))
        return None

    def _disagreement(self, flow, valid, T_cur_kf) -> tuple[float, np.ndarray]:
        """(share of flow-valid keyframe pixels with depth that disagree with the rigid flow, the raw mover mask)."""
        raw, disagree = flow_disagreement(flow, valid, self.kf_depth, T_cur_kf, self.K, self.mono.mask)
        n = int((valid & (self.kf_depth > 0)).sum())
        return float(disagree.sum()) / max(n, 1), raw

    def estimate(self, m: Matches) -> tuple[_Choice | None, str]:
        """The motion model chosen for these matches, or (None, why none held)."""
        mc, sc = self.mono.motion, self.mono.scale
        if len(m) < self.mono.flow.min_matches:
            return None, "too_few_pixels"
        e = None
        if mc.policy != "pnp_only":
            e = essential_motion(m.pts_kf, m.pts_cur, self.K, mc)
            if e is not None and e.parallax_px >= mc.min_parallax_px and e.inlier_ratio >= mc.min_essential_inlier_ratio:
                inl = e.inliers
                s, z, ok = scale_and_depths(m.pts_kf[inl], m.pts_cur[inl], m.depth_kf[inl], e.T_cur_kf, self.K, sc)
                if s.valid:
                    T = to_T(e.T_cur_kf[:3, :3], s.scale * e.T_cur_kf[:3, 3])
                    if self._plausible(invert_se3(T)):
                        span = SpanFrame.of(m.pts_kf[inl], z, ok, self.kf_depth.shape[1], s.scale) if sc.span_consistent else None
                        return _Choice("essential", T, e, s.scale, s.spread, e.parallax_px, span), "ok"
        if mc.policy != "essential_only":
            if e is not None and e.parallax_px >= mc.min_rotation_parallax_px and e.inlier_ratio >= mc.min_essential_inlier_ratio:
                inl = e.inliers
                r = translation_given_rotation(m.pts_kf[inl], m.depth_kf[inl], m.pts_cur[inl], e.T_cur_kf[:3, :3], self.K, mc)
                if r is not None and r.inlier_ratio >= mc.min_rotation_pnp_inlier_ratio and self._plausible(invert_se3(r.T_cur_kf)):
                    full = np.zeros(len(m), bool)
                    full[np.flatnonzero(inl)[r.inliers]] = True  # inliers over all matches, as for the other models
                    r.inliers = full
                    return _Choice("rotation_pnp", r.T_cur_kf, r, float(np.linalg.norm(r.T_cur_kf[:3, 3])), parallax=e.parallax_px), "ok"
            p = self._pnp(m)
            if p is not None:
                return p, "ok"
        return None, "low_inliers"

    def _checked(self, m: Matches, flow, valid) -> tuple[_Choice | None, str, np.ndarray | None]:
        """``estimate`` plus the rigid-flow check (``MotionConfig.max_rigid_disagreement``);
        returns the choice, why none held, and its raw disagreement mask."""
        choice, why = self.estimate(m)
        if choice is None:
            return None, why, None
        frac, raw = self._disagreement(flow, valid, choice.T_cur_kf)
        if choice.model == "essential" and frac > self.mono.motion.max_rigid_disagreement and self.mono.motion.policy != "essential_only":
            p = self._pnp(m)
            if p is not None:
                frac_p, raw_p = self._disagreement(flow, valid, p.T_cur_kf)
                if frac_p < frac:
                    return p, "ok", raw_p
        return choice, "ok", raw

    def _result(self, T_kf_cur: np.ndarray, est: MotionEstimate, valid_ratio: float, n: int) -> AlignResult:
        info = sigma_information(self.mono.trans_sigma_ratio * self.median_depth, np.radians(self.mono.rot_sigma_deg))
        return AlignResult(T_kf_cur, info, True, "ok", inlier_ratio=est.inlier_ratio, valid_ratio=valid_ratio, num_points=n, method="flow")

    def _matches(self, flow, valid, gray, exclude) -> Matches:
        m = sample_matches(flow, valid, self.kf_depth, self.mono.flow, exclude)
        if self.mono.flow.klt_refine:
            m = refine_klt(self.chain.kf_gray, gray, m, self.mono.flow)
        return m

    # --- per frame ------------------------------------------------------------------------------

    def track(self, image, depth=None, T_prev_cur_posenet=None, timer=None, init_flow=None) -> FlowTrackOutcome:
        """Pose of ``image`` relative to the keyframe. ``T_prev_cur_posenet``: PoseNet's
        ``T_prev_cur`` (4x4) or a callable giving it; called only when no geometric model holds.
        ``depth`` is unused (monocular frames have none between keyframes). ``init_flow``: an
        approximation of the flow from the previous frame (``vo.mono.two_view``)."""
        if self.kf_depth is None:
            raise RuntimeError("FlowTracker.track before set_keyframe")
        with _maybe(timer, "flow"):
            flow, valid, gray = self.chain.peek(image, init_flow)
        kf_ok = self.kf_depth > 0
        valid_ratio = float((valid & kf_ok).sum()) / max(int(kf_ok.sum()), 1)
        exclude = self._exclude()
        with _maybe(timer, "motion"):
            m = self._matches(flow, valid, gray, exclude)
            choice, why, raw = self._checked(m, flow, valid)
        mask_kf = mask_cur = None
        if choice is not None and self.cfg.use_masks and self.mono.mask.enabled:
            with _maybe(timer, "mask"):
                mask_kf = clean_mask(raw, self.mono.mask)
                used = exclude if exclude is not None else np.zeros_like(mask_kf)
                if float((mask_kf & ~used).mean()) > self.cfg.tracker.realign_mask_growth:
                    m2 = self._matches(flow, valid, gray, used | mask_kf)
                    c2, _, raw2 = self._checked(m2, flow, valid)
                    if c2 is not None:
                        choice, m = c2, m2
                        mask_kf = mask_kf | clean_mask(raw2, self.mono.mask)
                if self.kf_votes is None:
                    self.kf_votes = np.zeros(mask_kf.shape, np.uint16)
                self.kf_votes += mask_kf
                self.kf_checks += 1
                mask_cur = carry_mask(mask_kf, flow)

        if choice is not None:
            inl = m.subset(choice.est.inliers)
            span_id = -1
            if choice.model == "essential":
                self._measure_exponent(inl, choice.T_cur_kf)
                if choice.span is not None:
                    span_id = self._span_counter
                    self._span_counter += 1
                    self._span[span_id] = choice.span
            self._geometry = [*self._geometry[-1:], _Tracked(image, inl, choice.T_cur_kf, choice.model == "essential", flow, valid,
                                                             span_id=span_id)]
            T_kf_cur = invert_se3(choice.T_cur_kf)
            out = FlowTrackOutcome(
                T_kf_cur, "ok", choice.model, self._result(T_kf_cur, choice.est, valid_ratio, len(m)), 1,
                mask_cur=mask_cur, model=choice.model, scale=choice.scale, scale_spread=choice.spread,
                parallax_px=choice.parallax, inlier_ratio=choice.est.inlier_ratio, matches=len(m), mask_kf=mask_kf, flow=flow,
            )
            if (choice.model == "essential" and choice.est.inlier_ratio < self.mono.keyframe_min_inlier_ratio
                    and choice.parallax >= self.mono.keyframe_min_parallax_px):
                out.keyframe_hint = "inliers"
            out.span_id = span_id
            if self.mono.refine:
                self._refine(out, image, timer)
            self.consecutive_lost = 0
        else:
            pn = T_prev_cur_posenet() if callable(T_prev_cur_posenet) else T_prev_cur_posenet
            if pn is not None:
                T_kf_cur = self.T_kf_prev @ np.asarray(pn, np.float64)
                out = FlowTrackOutcome(T_kf_cur, "posenet", "posenet", None, 0, model="posenet", matches=len(m), flow=flow,
                                       degraded=self.mono.rescue_on_fallback)
                self.consecutive_lost = 0
            else:
                T_kf_cur = self.T_kf_prev @ self.T_prev_cur_velocity
                res = failed_result(T_kf_cur, why, "flow", valid_ratio=valid_ratio, num_points=len(m))
                out = FlowTrackOutcome(T_kf_cur, "lost", "constant_velocity", res, 0, model="constant_velocity", matches=len(m), flow=flow)
                self.consecutive_lost += 1
        out.depth_exponent = self.kf_exponent
        self.chain.commit(flow, valid, gray)
        self._advance(out)
        return out

    def _measure_exponent(self, inl: Matches, T_cur_kf: np.ndarray) -> None:
        """Feed the depth exponent's estimator with an essential-matrix frame's inliers."""
        if not self.calibration.estimating:  # off, or a fixed exponent: nothing to measure
            return
        rho = inverse_depth_unit_baseline(inl.pts_kf, inl.pts_cur, T_cur_kf[:3, :3], T_cur_kf[:3, 3], self.K)
        self.calibration.update(self.calibration.raw(inl.depth_kf, self.kf_exponent), rho)

    def _refine(self, out: FlowTrackOutcome, image, timer) -> None:
        """The direct aligner from the flow pose; kept when it succeeds close to it."""
        with _maybe(timer, "align"):
            r = self.aligner.align(image, None, out.T_kf_cur, exclude_mask=self.prev_mask)
        if not r.success:
            return
        dt, dr = pose_error(r.T_kf_cur, out.T_kf_cur)
        if dt <= self.mono.refine_max_change_ratio * self.median_depth and dr <= self.mono.refine_max_change_deg:
            out.T_kf_cur, out.result, out.refined = r.T_kf_cur, r, True
