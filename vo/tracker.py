"""Frame-to-keyframe tracking: initial guesses, alignment, moving-object mask, tracking-loss checks.

Per frame, ``Tracker.track`` returns the current frame's pose relative to the current keyframe,
``T_kf_cur`` (maps current-frame points into the keyframe), and a status:

- guesses: constant velocity (the last frame-to-frame motion applied again), PoseNet's
  ``T_prev_cur`` when a predictor gave one, and "no motion" (the previous frame's pose). The pose
  mode orders them: ``align`` = constant velocity, then no motion; ``both`` = PoseNet, then
  constant velocity; ``posenet`` = PoseNet alone, no alignment.
- alignment against the keyframe (prepared once per keyframe) from the first guess, excluding the
  previous frame's mover mask (movers move little between frames; the mask is dilated); the next
  guess is tried when it fails or when the motion it implies is implausible (``TrackerConfig``
  bounds on frame-to-frame motion).
- moving-object mask at the result (sensor depth: warped keyframe depth vs the frame's depth,
  ``vo.dynamic_mask``); if it grew beyond the mask used, the frame is aligned once more with it.
- when every guess fails the frame is *lost*: its pose is the first guess (PoseNet or constant
  velocity), never NaN; the pipeline counts it and, after ``lost_frames_before_new_keyframe``
  consecutive losses, starts a new keyframe from the latest frame.
"""

from __future__ import annotations

import contextlib
import dataclasses
from dataclasses import dataclass

import numpy as np

from vo.align import AlignResult, align, make_aligner
from vo.align.direct import warm_up
from vo.align.result import invert_se3, pose_error
from vo.config import VOConfig
from vo.dynamic_mask import DynamicMaskConfig, DynamicMasks, dynamic_mask, signed_depth_difference


@dataclass
class TrackOutcome:
    T_kf_cur: np.ndarray  # (4, 4) float64, always finite
    status: str  # "ok" | "lost" | "posenet" (pose mode posenet: no alignment to judge it)
    guess: str  # the guess the accepted pose started from ("constant_velocity", "posenet", "no_motion")
    result: AlignResult | None  # the accepted alignment (the last failed one when lost; None for posenet)
    attempts: int  # alignments run
    masks: DynamicMasks | None = None
    mask_cur: np.ndarray | None = None  # movers in the current frame (what the frame's fusion leaves out)
    realigned: bool = False
    # The pose came from a fallback while the previous frame tracked well (the flow tracker: no
    # geometric model held): the loop makes the previous frame a keyframe and tracks again.
    degraded: bool = False
    keyframe_hint: str | None = None  # the tracker's own reason to make this frame a keyframe (flow: "inliers")
    span_id: int = -1  # the tracker's tag for this frame in ``span_step_factors`` (-1: none)

    @property
    def lost(self) -> bool:
        return self.status == "lost"


_KEEP = object()  # set_keyframe: keep the previous frame's mask


class TrackerBase:
    """What every tracker the VO loop can use shares: the keyframe, the motion state (previous
    frame relative to the keyframe, last frame-to-frame motion), the keyframe's mover votes."""

    def __init__(self, cfg: VOConfig):
        self.cfg = cfg
        self.aligner = make_aligner(cfg.align)
        self.kf_image: np.ndarray | None = None
        self.kf_depth: np.ndarray | None = None
        self.kf_exclude: np.ndarray | None = None  # keyframe pixels left out of its reference
        self.K: np.ndarray | None = None
        self.median_depth = 1.0
        self.T_kf_prev = np.eye(4)  # previous frame in the keyframe
        self.T_prev_cur_velocity = np.eye(4)  # last frame-to-frame motion
        self.prev_mask: np.ndarray | None = None
        self.consecutive_lost = 0
        # Movers in the keyframe, voted by the frames tracked against it: a pixel that later
        # frames see *through* (or whose flow is not rigid) was a mover when the keyframe was taken.
        self.kf_votes: np.ndarray | None = None
        self.kf_checks = 0

    def keyframe_depth(self, image, depth) -> tuple[np.ndarray, float]:
        """(the depth a new keyframe ``image`` keeps, a factor for its edge's length): here the
        depth as it comes and 1."""
        return depth, 1.0

    def span_step_factors(self, image) -> dict[int, float]:
        """Factors for the translations of the frames tracked against the keyframe that ends with
        ``image`` becoming the next one, by ``TrackOutcome.span_id``: here none."""
        return {}

    def keyframe_mover_votes(self) -> np.ndarray | None:
        """Keyframe pixels flagged as movers by at least ``keyframe_mask_vote_fraction`` of the
        frames whose mask was computed against it (None when none was)."""
        if self.kf_votes is None or self.kf_checks == 0:
            return None
        need = max(1.0, self.cfg.tracker.keyframe_mask_vote_fraction * self.kf_checks)
        return self.kf_votes >= need

    def _advance(self, outcome: TrackOutcome) -> None:
        # Re-project onto SE(3): constant-velocity guesses multiply poses frame after frame, and
        # float rounding in R would otherwise roughly double each frame (1e-5 after ~40 frames).
        outcome.T_kf_cur = orthonormalized(outcome.T_kf_cur)
        T_prev_cur = invert_se3(self.T_kf_prev) @ outcome.T_kf_cur
        if outcome.status != "lost":
            self.T_prev_cur_velocity = T_prev_cur
        self.T_kf_prev = outcome.T_kf_cur
        self.prev_mask = outcome.mask_cur


class Tracker(TrackerBase):
    """Dense direct alignment against the keyframe (RGB-D, or network depth with ``pose`` both/align)."""

    def __init__(self, cfg: VOConfig, mask_cfg: DynamicMaskConfig | None = None):
        super().__init__(cfg)
        self.mask_cfg = mask_cfg or cfg.mask
        if cfg.align.method == "direct":
            warm_up(cfg.align.direct)  # the aligner's kernels compiled / loaded before the first frame

    # --- keyframes ------------------------------------------------------------------------------

    def set_keyframe(
        self,
        image: np.ndarray,
        depth: np.ndarray,
        K: np.ndarray,
        median_depth: float,
        exclude_mask: np.ndarray | None = None,
        T_newkf_prev: np.ndarray | None = None,
        aligner=None,
        prev_mask=_KEEP,
        kf_id: int | None = None,
    ) -> None:
        """Track against a new keyframe from now on. ``T_newkf_prev``: the previous frame's pose in
        the new keyframe (identity when the new keyframe *is* the previous frame, the usual case).
        ``aligner``: one already prepared for this keyframe (else it is prepared here).
        ``prev_mask``: movers in the previous frame, excluded from the next alignment (default: the
        mask the last tracked frame found; a rescue keyframe made from an earlier frame passes its
        mask). A new keyframe ends a tracking loss (``consecutive_lost`` = 0). ``kf_id``: its
        pose-graph id (used by the flow tracker's tracks; unused here)."""
        if aligner is None:
            aligner = make_aligner(self.cfg.align)
            aligner.set_keyframe(image, depth, K, exclude_mask)
        self.aligner = aligner
        self.kf_image = image
        self.kf_depth = depth
        self.kf_exclude = None if exclude_mask is None else np.asarray(exclude_mask, bool)
        self.K = np.asarray(K, dtype=np.float64)
        self.median_depth = float(median_depth)
        self.T_kf_prev = np.eye(4) if T_newkf_prev is None else np.asarray(T_newkf_prev, dtype=np.float64)
        self.kf_votes = None
        self.kf_checks = 0
        self.consecutive_lost = 0
        if prev_mask is not _KEEP:
            self.prev_mask = prev_mask

    def _update_reference(self, timer) -> None:
        """Re-prepare the keyframe without the movers later frames found in it (the keyframe's
        own mask could only judge what the previous view saw; the first keyframe has none)."""
        votes = self.keyframe_mover_votes()
        if votes is None:
            return
        used = self.kf_exclude if self.kf_exclude is not None else np.zeros_like(votes)
        if float((votes & ~used).mean()) <= self.cfg.tracker.realign_mask_growth:
            return
        with _maybe(timer, "keyframe"):
            self.kf_exclude = used | votes
            self.aligner.set_keyframe(self.kf_image, self.kf_depth, self.K, self.kf_exclude)

    # --- per frame ------------------------------------------------------------------------------

    def guesses(self, T_prev_cur_posenet: np.ndarray | None) -> list[tuple[str, np.ndarray]]:
        """(name, T_kf_cur_init) in the order the pose mode tries them."""
        damp = self.cfg.tracker.velocity_damping
        vel = self.T_prev_cur_velocity
        if damp < 1.0:
            vel = _scale_motion(vel, damp)
        cv = ("constant_velocity", self.T_kf_prev @ vel)
        still = ("no_motion", self.T_kf_prev.copy())
        mode = self.cfg.pose
        if mode == "align" or T_prev_cur_posenet is None:
            return [cv, still]
        pn = ("posenet", self.T_kf_prev @ np.asarray(T_prev_cur_posenet, dtype=np.float64))
        if mode == "posenet":
            return [pn]
        return [pn, cv]

    def _strays_from_posenet(self, T_kf_cur: np.ndarray, guesses) -> bool:
        """Pose mode "both": is the alignment further from PoseNet's guess than the configured bounds?"""
        c = self.cfg.tracker
        if self.cfg.pose != "both" or guesses[0][0] != "posenet":
            return False
        if c.max_posenet_deviation_ratio <= 0 and c.max_posenet_deviation_deg <= 0:
            return False
        dt, dr = pose_error(T_kf_cur, guesses[0][1])
        far_t = c.max_posenet_deviation_ratio > 0 and dt > c.max_posenet_deviation_ratio * self.median_depth
        far_r = c.max_posenet_deviation_deg > 0 and dr > c.max_posenet_deviation_deg
        return far_t or far_r

    def _plausible(self, T_kf_cur: np.ndarray) -> bool:
        """Frame-to-frame motion within the absolute bounds."""
        c = self.cfg.tracker
        dt, dr = pose_error(invert_se3(self.T_kf_prev) @ T_kf_cur, np.eye(4))
        return dt <= c.max_frame_translation_ratio * self.median_depth and dr <= c.max_frame_rotation_deg

    def _jumped(self, T_kf_cur: np.ndarray, T_init: np.ndarray) -> bool:
        """Far from the guess it started at: maybe a wrong local minimum (worth a second opinion)."""
        c = self.cfg.tracker
        dt, dr = pose_error(T_kf_cur, T_init)
        return dt > c.max_velocity_change_ratio * self.median_depth or dr > c.max_velocity_change_deg

    def _agreement(self, T_kf_cur: np.ndarray, depth: np.ndarray) -> float:
        """Share of the keyframe's valid pixels whose depth the current frame confirms (|signed
        D_diff| < ``agreement_ddiff``) at this pose: a fixed yardstick to compare two poses by (the
        aligners' inlier ratios use residual scales fitted at each pose)."""
        s = signed_depth_difference(self.kf_depth, depth, invert_se3(T_kf_cur), self.K, self.mask_cfg)
        with np.errstate(invalid="ignore"):
            return float(np.mean(np.abs(s) < self.cfg.tracker.agreement_ddiff))

    def _better(self, a: AlignResult, b: AlignResult, depth, margin: float = 0.0) -> bool:
        """Is alignment ``a`` better than ``b`` (by more than ``margin``)? Depth agreement when the
        frame has depth, else the inlier ratio."""
        if depth is not None and self.kf_depth is not None:
            return self._agreement(a.T_kf_cur, depth) > self._agreement(b.T_kf_cur, depth) + margin
        return a.inlier_ratio > b.inlier_ratio + margin

    def _align_fine(self, image, depth, T_init, exclude_mask) -> AlignResult | None:
        """The direct aligner on its finest ``tracker.fine_levels`` levels (None for Open3D)."""
        ref = getattr(self.aligner, "reference", None)
        levels = self.cfg.tracker.fine_levels
        if ref is None or levels >= self.aligner.cfg.levels:
            return None
        cfg = dataclasses.replace(self.aligner.cfg, levels=levels)
        return align(ref, image, depth, ref.K, T_init, cfg, exclude_mask)

    def _mask(self, result: AlignResult, depth: np.ndarray | None) -> DynamicMasks | None:
        if not self.cfg.use_masks or depth is None or self.kf_depth is None:
            return None
        use_outliers = self.cfg.mask_residual_outliers and result.outlier_mask is not None
        return dynamic_mask(
            self.kf_depth,
            result.T_cur_kf,
            self.K,
            depth,
            self.mask_cfg,
            outlier_mask_kf=result.outlier_mask if use_outliers else None,
            inlier_mask_kf=result.inlier_mask if use_outliers else None,
        )

    def track(
        self, image: np.ndarray, depth: np.ndarray | None, T_prev_cur_posenet: np.ndarray | None = None, timer=None
    ) -> TrackOutcome:
        """Pose of the current frame relative to the keyframe; updates the motion state."""
        guesses = self.guesses(T_prev_cur_posenet)
        if self.cfg.pose == "posenet" and T_prev_cur_posenet is not None:
            outcome = TrackOutcome(guesses[0][1], "posenet", "posenet", None, 0)
            self._advance(outcome)
            return outcome
        tries = guesses if self.cfg.tracker.retry_other_guess else guesses[:1]
        accepted: TrackOutcome | None = None
        last: AlignResult | None = None
        attempts = 0
        for name, T_init in tries:
            with _maybe(timer, "align"):
                r = self.aligner.align(image, depth, T_init, exclude_mask=self.prev_mask)
            attempts += 1
            last = r
            if not (r.success and self._plausible(r.T_kf_cur)):
                continue
            accepted = TrackOutcome(r.T_kf_cur, "ok", name, r, attempts)
            if self._jumped(r.T_kf_cur, T_init):
                # Far from its guess: maybe a wrong minimum the coarse levels led to (a mover
                # dominating the small images). Second opinion: the fine levels only, from the
                # same guess; the result more of the keyframe's points agree with wins.
                with _maybe(timer, "align"):
                    r2 = self._align_fine(image, depth, T_init, self.prev_mask)
                if r2 is not None:
                    attempts += 1
                    if r2.success and self._plausible(r2.T_kf_cur) and self._better(r2, r, depth):
                        accepted = TrackOutcome(r2.T_kf_cur, "ok", name, r2, attempts)
            break
        if accepted is not None and self._strays_from_posenet(accepted.T_kf_cur, guesses):
            outcome = TrackOutcome(guesses[0][1].copy(), "posenet", "posenet", None, attempts)
            self.consecutive_lost = 0
            self._advance(outcome)
            return outcome
        if accepted is None:
            name, T_init = guesses[0]
            outcome = TrackOutcome(T_init.copy(), "lost", name, last, attempts)
            self.consecutive_lost += 1
            self._advance(outcome)
            return outcome
        accepted.attempts = attempts

        self.consecutive_lost = 0
        with _maybe(timer, "mask"):
            masks = self._mask(accepted.result, depth)
        if masks is not None:
            if self.kf_votes is None:
                self.kf_votes = np.zeros(masks.kf.shape, np.uint16)
            self.kf_votes += masks.kf
            self.kf_checks += 1
            self._update_reference(timer)
            accepted.masks = masks
            accepted.mask_cur = masks.cur
            used = self.prev_mask if self.prev_mask is not None else np.zeros_like(masks.cur)
            growth = float((masks.cur & ~used).mean())
            if growth > self.cfg.tracker.realign_mask_growth:
                with _maybe(timer, "align"):
                    r2 = self.aligner.align(image, depth, accepted.T_kf_cur, exclude_mask=masks.cur)
                accepted.attempts += 1
                # kept unless fewer of the keyframe's points agree with it (coarse-to-fine restarts
                # at the coarsest level and can fall into another minimum)
                if r2.success and self._plausible(r2.T_kf_cur) and self._better(r2, accepted.result, depth, margin=-0.02):
                    accepted.T_kf_cur, accepted.result, accepted.realigned = r2.T_kf_cur, r2, True
        self._advance(accepted)
        return accepted

def orthonormalized(T: np.ndarray) -> np.ndarray:
    """T with its rotation block replaced by the nearest rotation (SVD)."""
    U, _, Vt = np.linalg.svd(T[:3, :3])
    out = np.array(T, dtype=np.float64, copy=True)
    R = U @ Vt
    if np.linalg.det(R) < 0:  # a reflection: flip the weakest axis
        U[:, -1] *= -1
        R = U @ Vt
    out[:3, :3] = R
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out


def _scale_motion(T: np.ndarray, f: float) -> np.ndarray:
    """The motion f x T along the geodesic (f in [0, 1])."""
    from scipy.spatial.transform import Rotation

    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(f * Rotation.from_matrix(T[:3, :3]).as_rotvec()).as_matrix()
    out[:3, 3] = f * T[:3, 3]
    return out


def _maybe(timer, name: str):
    return timer.stage(name) if timer is not None else contextlib.nullcontext()
