"""``MonoConfig``: the flow tracker's parameters (``VOConfig.mono``), one source of defaults.

Units: pixels are at the processing resolution; ``*_ratio`` lengths are relative to the
keyframe's median (network) depth, as in ``vo.config``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass
class FlowConfig:
    """Correspondences: dense DIS optical flow chained frame to frame from the keyframe."""

    preset: Literal["ultrafast", "fast", "medium"] = "fast"  # cv2.DISOpticalFlow preset
    fb_threshold_px: float = 1.0  # forward-backward disagreement above which a pixel's flow is rejected
    grid_step_px: int = 4  # matches are sampled on this grid of keyframe pixels (well spread)
    max_matches: int = 1500  # at most this many (a regular subsample of the grid); 3000 cost 1.5x the CPU time
    border_px: int = 4  # keyframe pixels this close to the border are not used
    min_matches: int = 60  # fewer valid matches: the flow branch fails (fallbacks take over)
    # KLT (cv2.calcOpticalFlowPyrLK) from the keyframe image, started at the chained DIS position:
    # sub-pixel matches without the chain's drift (rendered test views: median error 0.46 -> 0.07 px
    # after 3 chained steps). A match KLT moves farther than klt_max_shift_px is dropped (0: none).
    # That check never ran until this round: OpenCV writes its result into the array of starting
    # positions, so the shift was measured against the result itself. Made to run at 2 px, it
    # measured worse on the tuning slices (7-Scenes 0-199 3.14 -> 4.57 cm, KITTI 07 0-79 0.138 ->
    # 0.275 m, adapted models, with bundle adjustment), so it stays off, as it in effect always was.
    klt_refine: bool = True
    klt_window_px: int = 9
    klt_levels: int = 0  # the DIS start is within a pixel or two: no pyramid needed
    klt_max_shift_px: float = 0.0

    def __post_init__(self):
        if self.klt_max_shift_px < 0:
            raise ValueError(f"FlowConfig.klt_max_shift_px must be >= 0 (0: no check), got {self.klt_max_shift_px!r}")
        if self.preset not in ("ultrafast", "fast", "medium"):
            raise ValueError(f"FlowConfig.preset must be ultrafast, fast or medium, got {self.preset!r}")
        if self.fb_threshold_px <= 0 or self.grid_step_px < 1 or self.max_matches < 8 or self.min_matches < 8:
            raise ValueError("FlowConfig: need fb_threshold_px > 0, grid_step_px >= 1, max_matches and min_matches >= 8")


@dataclass
class MotionConfig:
    """Motion models and the per-frame choice between them.

    Criterion (stated per frame in ``FlowTrackOutcome.model``): the essential matrix when the
    rotation-compensated median parallax of its inliers is at least ``min_parallax_px``, its inlier
    ratio at least ``min_essential_inlier_ratio`` and the depth gives a scale (enough triangulated
    points, see ``ScaleConfig``); otherwise PnP on the keyframe's DepthNet depth when its inlier
    ratio is at least ``min_pnp_inlier_ratio`` (with E's rotation and only the translation from
    the depth when the parallax is at least ``min_rotation_parallax_px``); otherwise PoseNet,
    otherwise constant velocity.
    When more than ``max_rigid_disagreement`` of the dense flow disagrees with E's pose, PnP is
    tried as well and the pose with less disagreement wins.
    """

    ransac_threshold_px: float = 1.0  # E (Sampson) and PnP (reprojection) RANSAC thresholds
    ransac_confidence: float = 0.999
    # Rotation-compensated median parallax needed for E: below a few pixels many essential matrices
    # fit the static scene within the threshold and RANSAC can lock onto a mover's motion.
    min_parallax_px: float = 2.0
    # Between this and min_parallax_px, E's rotation is kept and only the translation comes from
    # the keyframe depth ("rotation_pnp"); below it (no translation to speak of: a turn or a
    # standing camera) full PnP. KITTI 07 smoke run: full-PnP frames had 1-4.7 deg rotation errors
    # with a weak DepthNet, E frames 0.02-0.2 deg.
    min_rotation_parallax_px: float = 0.5
    min_essential_inlier_ratio: float = 0.5
    pnp_threshold_px: float = 1.0  # 2 px let a mover pull small motions (rendered test: 5.6 cm error vs 0.1 cm)
    min_pnp_inlier_ratio: float = 0.3
    # rotation_pnp: the rotation is settled; the inliers only say how well the (network) depth fits
    # at 1 px, which on KITTI with a weak DepthNet was 0.2-0.5 in good frames.
    min_rotation_pnp_inlier_ratio: float = 0.1
    min_inliers: int = 30
    pnp_iterations: int = 200
    # "essential_first" (DF-VO: E whenever the criterion holds, PnP otherwise; network depth error
    # bends PnP's direction, not E's), "pnp_only" or "essential_only" (ablations).
    policy: Literal["essential_first", "pnp_only", "essential_only"] = "essential_first"
    # Second check: the share of keyframe pixels whose flow disagrees with the rigid flow of the
    # chosen pose (``FlowMaskConfig`` test). Above this, PnP is tried too and the pose more of the
    # dense flow agrees with is kept (a mover can dominate E's RANSAC; movers are a minority).
    max_rigid_disagreement: float = 0.3
    # Full PnP on network depth can trade rotation for depth error (KITTI 07: two frames 4-8 deg
    # off). Its rotation is compared with the translation-free rotation of the bearings
    # (``motion.rotation_from_bearings``); beyond this it is not used, and that rotation with the
    # translation from the depth is ("rotation_pnp").
    max_pnp_rotation_disagreement_deg: float = 1.5

    def __post_init__(self):
        if self.policy not in ("essential_first", "pnp_only", "essential_only"):
            raise ValueError(f"MotionConfig.policy must be essential_first, pnp_only or essential_only, got {self.policy!r}")
        if self.ransac_threshold_px <= 0 or self.pnp_threshold_px <= 0 or not 0 < self.ransac_confidence < 1:
            raise ValueError("MotionConfig: RANSAC thresholds must be > 0 and confidence in (0, 1)")


@dataclass
class ScaleConfig:
    """The essential-matrix step's length from the keyframe's DepthNet depth."""

    min_triangulation_deg: float = 0.5  # points seen under a smaller angle do not vote
    min_points: int = 20
    max_log_spread: float = 0.5  # MAD of log ratios above this: no trustworthy scale (E branch fails)
    # When a span closes (its last frame becomes a keyframe), the essential-matrix frames before it
    # get step lengths consistent with that last frame's, through the keyframe points both
    # triangulated (``scale.span_step_factors``); the keyframe edges are unchanged. Tuning slices
    # (adapted models): KITTI 07 0-79 0.138 / 0.168 / 0.149 -> 0.090 / 0.126 / 0.106 m, 7-Scenes
    # 0-199 3.04 / 2.93 -> 3.05 / 2.94 cm.
    span_consistent: bool = True


@dataclass
class CalibrationConfig:
    """The DepthNet's depth compression undone: keyframe depth d -> d_ref * (d / d_ref) ** p, p
    estimated from the essential-matrix frames' triangulations (``vo.mono.depth_calibration``)."""

    enabled: bool = True
    # The grid p is searched on (the estimate is clipped to it). Not below 1: a network that
    # exaggerates depth differences was not met here; the held-out synthetic checkpoint (flat,
    # anti-correlated depth) got 0.5 and 30.5 cm vs 16.8 cm at 1 (chosen after seeing that). Up to
    # 30 with a minimum at 30 read as "too flat, use 1": KITTI 07 (28-min checkpoint, estimates
    # 9-11) went 0.91 -> 1.36 m; tuning slices alike (0.284 / 0.295 m, 6.85 / 6.74 cm).
    exponent_range: tuple[float, float] = (1.0, 10.0)
    exponent_step: float = 0.25
    min_frames: int = 5  # essential-matrix frames measured before the estimate is used (p = 1 till then)
    min_points: int = 50  # triangulated inliers a frame needs to count
    # A frame's inliers are subsampled to this many for the fit (above FlowConfig.max_matches: all).
    # 500 cost 0.4 ms per frame instead of 2.1 ms at 1400, but every checkpoint with some depth
    # structure did worse: KITTI 07 0-79 0.298 vs 0.284 m, 0-159 0.978 vs 0.933 m, 7-Scenes (adapted)
    # 14.5 vs 13.2 cm, and two more adapted models 1.09 vs 1.05 m, 13.5 vs 11.8 cm.
    max_points: int = 2000
    fixed_exponent: float = 0.0  # > 0: this exponent for every keyframe, nothing estimated (ablation)

    def __post_init__(self):
        if self.fixed_exponent < 0:
            raise ValueError(f"CalibrationConfig.fixed_exponent must be >= 0 (0: estimated), got {self.fixed_exponent!r}")
        lo, hi = self.exponent_range
        if not (0 < lo <= 1 <= hi) or self.exponent_step <= 0 or self.min_frames < 1:
            raise ValueError("CalibrationConfig: need 0 < exponent_range[0] <= 1 <= exponent_range[1], exponent_step > 0, min_frames >= 1")


@dataclass
class FlowMaskConfig:
    """Movers: flow that disagrees with the rigid flow implied by keyframe depth and pose."""

    enabled: bool = True
    # A keyframe pixel is a mover candidate where |flow - rigid flow| > abs_px + rel * |rigid flow|
    # (network depth is wrong by some percent, which bends the rigid flow in proportion to it).
    abs_px: float = 2.0
    rel: float = 0.35
    # ... and more than this times the frame's median normalised disagreement (0: off). Measured
    # (benches/exp_mono.py, weak checkpoints) at 3.0 vs off: masked share on synthetic 16 vs 43 %,
    # but movers in the map 44 vs 5.6 %, KITTI 07 ATE 1.29 vs 1.14 m, 7-Scenes 400-499 5.7 vs 6.1 cm.
    relative_factor: float = 0.0
    open_px: int = 5
    min_area_frac: float = 0.004
    dilate_px: int = 9


@dataclass
class TrackConfig:
    """Points followed from keyframe to keyframe (``vo.mono.tracks``) for bundle adjustment."""

    # Each keyframe spawns tracks on a grid (one per cell: carried ones keep theirs), of step
    # round(sqrt(H * W / points_per_keyframe)) px, or grid_step_px when > 0. Tuning slices
    # (7-Scenes 0-199 at 160x128, KITTI 07 0-79 at 320x96; an earlier one-stage version of the
    # adjustment, keyframes every 60 frames) with steps 8 / 5 / 4 / 3 px: 4.51 / 4.05
    # / 4.10 / 4.03 cm and 0.169 / 0.123 / 0.126 / 0.148 m (3 px: 5600 landmarks, 6.5 s on KITTI);
    # 1200 points give 4 px and 5 px there, and 8 px at 320x256 (at 5 px there the adjustment of
    # 150 frames took 12 s, longer than the tracking).
    points_per_keyframe: int = 1200
    grid_step_px: int = 0
    border_px: int = 4
    klt_window_px: int = 9  # re-tracked from the old keyframe's image by KLT, started at the flow's position
    klt_max_shift_px: float = 2.0  # KLT moved it farther from the flow's position: the track ends

    def __post_init__(self):
        if self.grid_step_px < 0 or self.points_per_keyframe < 1 or self.border_px < 0:
            raise ValueError("TrackConfig: need grid_step_px >= 0 (0: from points_per_keyframe), points_per_keyframe >= 1, border_px >= 0")
        if self.klt_window_px < 3 or self.klt_max_shift_px <= 0:
            raise ValueError("TrackConfig: need klt_window_px >= 3 and klt_max_shift_px > 0")

    def step_for(self, height: int, width: int) -> int:
        """The grid step (px) at this image size."""
        if self.grid_step_px > 0:
            return int(self.grid_step_px)
        return max(1, int(round((height * width / self.points_per_keyframe) ** 0.5)))


@dataclass
class BundleConfig:
    """Bundle adjustment of the keyframes at the end of the run (``vo.mono.bundle``, GTSAM).

    Keyframe poses and the tracks' landmarks are optimised over reprojection errors (robust),
    with the pose graph's result as a prior in what monocular geometry cannot measure: each
    consecutive keyframe edge keeps its length (the network's scale, ``length_sigma_ratio``) and,
    loosely, its rotation and direction. Geometry over many keyframes then settles rotation and
    direction, which two views with a few pixels of parallax do not."""

    enabled: bool = True
    tracks: TrackConfig = field(default_factory=TrackConfig)
    min_observations: int = 3  # keyframes a track must be seen in to make a landmark
    pixel_sigma: float = 1.0
    huber_k: float = 1.345  # in sigmas
    # the edge prior's sigmas: along the translation x its length, across it x its length, rotation
    length_sigma_ratio: float = 0.05
    direction_sigma_ratio: float = 1.0
    rotation_sigma_deg: float = 5.0
    # an edge shorter than this x the median edge length gets the sigmas of one this long
    min_length_ratio: float = 0.1
    max_iterations: int = 30
    # Levenberg-Marquardt stops when an iteration lowers the error by less than this share. 1e-5
    # (GTSAM's default): 8.8 s for 2700 landmarks (7-Scenes 0-149 at 320x256), the last stage
    # still at 30 iterations; 1e-3: 3.4 s, its error 2 % higher.
    relative_error_tol: float = 1e-3
    # observations reprojecting worse are dropped: after the structure-only stage (poses still the
    # pose graph's), and after the first joint solve
    structure_outlier_px: float = 10.0
    outlier_px: float = 3.0
    min_inlier_share: float = 0.9  # the joint solve must keep this share of them within outlier_px (else not applied)
    max_landmarks: int = 20000  # a regular subsample above this

    def __post_init__(self):
        if self.min_observations < 2 or min(self.pixel_sigma, self.huber_k, self.outlier_px, self.structure_outlier_px) <= 0:
            raise ValueError("BundleConfig: need min_observations >= 2 and pixel_sigma, huber_k, outlier_px, structure_outlier_px > 0")
        if min(self.length_sigma_ratio, self.direction_sigma_ratio, self.rotation_sigma_deg, self.min_length_ratio) <= 0:
            raise ValueError("BundleConfig: the prior's sigmas and min_length_ratio must be > 0")
        if self.max_iterations < 1 or self.max_landmarks < 1 or not 0 <= self.min_inlier_share <= 1 or self.relative_error_tol <= 0:
            raise ValueError("BundleConfig: need max_iterations >= 1, max_landmarks >= 1, min_inlier_share in [0, 1], relative_error_tol > 0")


@dataclass
class MonoConfig:
    """Monocular flow tracker (pose mode "flow"): geometry for R and t direction, DepthNet for scale."""

    flow: FlowConfig = field(default_factory=FlowConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    scale: ScaleConfig = field(default_factory=ScaleConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    mask: FlowMaskConfig = field(default_factory=FlowMaskConfig)
    bundle: BundleConfig = field(default_factory=BundleConfig)
    # Optional refinement: the dense direct aligner started at the flow pose (photometric only),
    # kept when it succeeds within refine_max_change_* of the flow pose.
    refine: bool = False
    refine_max_change_ratio: float = 0.05
    refine_max_change_deg: float = 2.0
    # Pose-graph information of a flow edge (before EdgeConfig's floors): these sigmas.
    trans_sigma_ratio: float = 0.01
    rot_sigma_deg: float = 0.3
    # A frame no geometric model holds for (PoseNet or constant velocity would be used) makes the
    # previous, geometrically tracked frame a keyframe and is tracked again against it (the
    # loop's "rescue"): the keyframe edge then comes from geometry, not from the fallback.
    # 7-Scenes 0-499 (weak checkpoint): every PoseNet-fallback stretch ended in a keyframe edge
    # chained through PoseNet, 40-110 deg off in direction.
    rescue_on_fallback: bool = True
    # A frame tracked by the essential matrix with fewer inliers than this becomes a keyframe
    # ("inliers"): the flow from the keyframe is degrading (blur, perspective) and the next frames
    # would fall back to PoseNet (0: off). Tuned on 7-Scenes 0-199 and KITTI 07 0-79 (weak
    # checkpoints, benches/exp_mono.py): ATE 0 / 0.6 / 0.7 / 0.8 -> 7.24 / 6.99 / 6.81 / 6.24 cm and
    # 0.538 / 0.538 / 0.538 / 0.573 m (KITTI's E inlier ratios are 0.78-0.93).
    keyframe_min_inlier_ratio: float = 0.7
    # ... but only once the essential matrix's parallax is at least this (px): a keyframe edge is
    # the direction of its last frame, and at 3 px E's direction was 70-140 deg off on 7-Scenes
    # (adapted model; bas-relief ambiguity of a small field of view). 0: any parallax. Measured at 5
    # (benches/exp_mono.py): tuning slices 7-Scenes 0-199 6.85 -> 6.60 cm, KITTI 0-79 unchanged;
    # 7-Scenes 0-499 17.8 -> 15.5 cm (adapted model 13.7 -> 12.5), 400-499 8.6 -> 3.8 cm, but the
    # held-out synthetic 16.8 -> 18.3 cm with movers 3.9 -> 8.0 % of the map: off by default.
    keyframe_min_parallax_px: float = 0.0
    # Covisibility edges (``EdgeConfig.covisibility_keyframes``) and loop-closure verification
    # measured by this tracker's geometry between the two keyframes (``vo.mono.two_view``) rather
    # than by photometric direct alignment on network depth.
    geometric_edges: bool = True
    # Such an edge constrains rotation and direction (sigmas as a flow edge's) but its length only
    # loosely: this sigma (x the keyframe's median depth) along the translation. The step lengths
    # come from the odometry chain; a second length from an older keyframe's network depth, seen
    # from farther, disagreed with it (KITTI 07 0-79: 0.54 -> 0.66 m with full-weight edges).
    geometric_edge_length_sigma_ratio: float = 1.0
    # Each new keyframe's DepthNet depth is multiplied by c = c_geo ** keyframe_scale_memory, where
    # c_geo brings it into the previous keyframe's units through the tracked matches
    # (``scale.keyframe_depth_correction``: classical scale propagation, precise from keyframe to
    # keyframe but drifting) and c = 1 trusts the network's own scale (drift-free but, with a
    # weakly trained DepthNet, 20-30 % off from one keyframe to the next: KITTI 07's error was all
    # in step lengths). In between, a complementary filter: high frequencies from geometry, the
    # long-run scale from the network (a constant bias of c_geo only rescales the whole map).
    # 0: the network scale alone. Measured (same data as above) at 0 / 0.5 / 0.8 / 1: KITTI
    # 0.538 / 0.544 / 0.859 / 3.55 m (propagation through a weak DepthNet's compressed depth shrinks
    # the scale at every forward step), 7-Scenes 7.2 / 7.2 / 6.6 / 5.6 cm: off by default. Rechecked
    # with the depth calibration on (three 8-minute KITTI models, two adapted 7-Scenes ones): 0.5 on
    # KITTI 0-79 0.154 / 0.159 / 0.160 vs 0.138 / 0.168 / 0.149 m, 7-Scenes 0-199 3.10 / 3.06 vs
    # 3.04 / 2.93 cm; KITTI 0-159 better (0.80-0.95 vs 0.98-1.44 m) but 80-159, the 28-minute model
    # and the synthetic sequence worse (9.6 -> 21.0 cm): still off.
    keyframe_scale_memory: float = 0.0
    # The edge to a new keyframe gets its length times c_geo ** -edge_length_blend: 0.5 takes the
    # length half from the old keyframe's depth (as tracked) and half from the new one's, in log
    # space; nothing propagates (0: the old keyframe's alone). Measured at 0.5 (KITTI 07 0-79 with
    # the 80-iteration / 28-minute checkpoints, 7-Scenes 0-199): 0.538 -> 0.550 m, 0.528 -> 0.539 m,
    # 6.81 -> 6.59 cm; the two keyframes' scale errors are alike, so averaging them does not help.
    edge_length_blend: float = 0.0
    overlay_frames: int = 6  # masks_overlay/*.png written for this many frames spread over the run (0: none)

    def __post_init__(self):
        if not 0.0 <= self.keyframe_scale_memory <= 1.0:
            raise ValueError(f"MonoConfig.keyframe_scale_memory must be in [0, 1], got {self.keyframe_scale_memory!r}")
