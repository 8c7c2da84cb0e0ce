"""``VOConfig``: every parameter of the VO loop, one source of defaults.

It nests the stage configs of the modules the loop calls (aligner, dynamic mask, pose graph, loop
closure, fusion, rerun logging, evaluation) plus the loop's own (keyframes, tracking, graph edges,
monocular mode). ``resolve`` (a pure function) turns it into the configuration a run uses: "auto"
depth and pose decided, and the settings that depend on the mode (``MONOCULAR_DEFAULTS``, the
checkpoint's depth range, ``NETWORK_DESCRIPTOR_DEFAULTS``) applied to every key the user did not
set. ``scvo run`` saves exactly that as ``DIR/config.yaml`` (``scvo_base.config.save_config``);
``load_vo_config`` reads one back (running it again reproduces the run), ``--set key=value``
overrides dotted keys (``scvo_base.config.apply_overrides``). Every float must be finite.

Units: lengths in the loop's own sections that must work for metric sensor depth *and* network
depth units are relative to the keyframe's median depth (``*_ratio``); the nested module configs
keep their own units (documented there).
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from scvo_base.config import apply_overrides, config_to_dict, load_config
from sequences.evaluation import EvaluationConfig
from vo.align import AlignerConfig
from vo.dynamic_mask import DynamicMaskConfig
from vo.fusion import FusionConfig
from vo.loop_closure import LoopClosureConfig
from vo.mono.config import MonoConfig
from vo.pose_graph import PoseGraphConfig
from vo.rerun_log import RerunLogConfig

# "auto" is resolved per run (``VOConfig.resolve``): depth "net" when a checkpoint is given, else
# "sensor"; pose "flow" (vo.mono: flow + essential matrix / PnP, DepthNet scale) with depth "net",
# else "align"; "both" (PoseNet guess refined by direct alignment) is the earlier monocular default.
DepthSource = Literal["auto", "sensor", "net"]
PoseSource = Literal["auto", "posenet", "align", "both", "flow"]  # flow: vo.mono.FlowTracker (VOConfig.mono)


@dataclass
class KeyframeConfig:
    """When the current frame becomes the next keyframe (any criterion suffices)."""

    max_translation_ratio: float = 0.10  # |t_kf_cur| / the keyframe's median depth
    max_rotation_deg: float = 12.0  # 7-Scenes ATE over 5/10/12/15 deg: 3.6/3.2/3.0/2.9 cm (benches/exp_vo.py)
    min_valid_ratio: float = 0.55  # overlap: share of the keyframe's points still seen by the frame
    min_inlier_ratio: float = 0.65  # alignment inliers (a mover or bad texture took over)
    max_frames: int = 60  # at most this many frames per keyframe (0 = no limit)
    min_frames: int = 2  # at least this many frames between keyframes (tracking loss excepted)

    def __post_init__(self):
        if self.max_translation_ratio <= 0 or self.max_rotation_deg <= 0:
            raise ValueError("KeyframeConfig: max_translation_ratio and max_rotation_deg must be > 0")
        if self.min_frames < 1 or self.max_frames < 0:
            raise ValueError(f"KeyframeConfig: need min_frames >= 1 and max_frames >= 0, got {self.min_frames}, {self.max_frames}")


@dataclass
class TrackerConfig:
    """Initial guesses, re-alignment with the moving-object mask, tracking-loss handling."""

    # A second alignment is tried from the other guess when the first fails (no motion since the
    # previous frame when the first was constant velocity; constant velocity after PoseNet).
    retry_other_guess: bool = True
    # Re-align once with the new dynamic mask when it covers more than this share of the image
    # beyond the mask used for the first alignment.
    realign_mask_growth: float = 0.01
    # Sanity bounds on the frame-to-frame motion (depth units relative to the keyframe median
    # depth, degrees); a successful alignment beyond them is treated as a failure.
    max_frame_translation_ratio: float = 0.25
    max_frame_rotation_deg: float = 20.0
    # A result this far from the guess it started at (same units) may be a wrong local minimum:
    # it is aligned again on the finest ``fine_levels`` pyramid levels only, from the same guess,
    # and the result more keyframe points agree with is kept (``agreement_ddiff``; inlier ratio
    # when the frame has no depth).
    max_velocity_change_ratio: float = 0.02
    max_velocity_change_deg: float = 2.0
    fine_levels: int = 2
    # Pose mode "both": an alignment that moved this far from PoseNet's guess (depth ratio, degrees)
    # is not trusted and PoseNet's pose is kept (status "posenet"): with a weak depth network direct
    # alignment can settle in a wrong minimum many degrees away. 0 disables the check.
    # Measured (benches/exp_vo.py mono): KITTI 07 21.5 -> 10.9 m, synthetic 9.2 -> 5.1 cm, 7-Scenes
    # unchanged (15.0 cm, never triggered).
    max_posenet_deviation_ratio: float = 0.1
    max_posenet_deviation_deg: float = 3.0
    # Two candidate poses are compared by the share of keyframe pixels whose depth the frame
    # confirms within this signed D_diff (~2 % of the depth).
    agreement_ddiff: float = 0.01
    # Consecutive lost frames after which the latest frame starts a new keyframe (recovery).
    lost_frames_before_new_keyframe: int = 2
    min_keyframe_depth_ratio: float = 0.2  # a frame needs this share of valid depth to be a keyframe
    # A keyframe pixel that this share of the frames tracked against it see *through* is a mover
    # in the keyframe: left out of its fusion (the keyframe's own mask only covers movers the
    # previous view could judge; the first keyframe has none).
    keyframe_mask_vote_fraction: float = 0.2
    # Constant-velocity damping: the predicted motion is this fraction of the last one.
    velocity_damping: float = 1.0

    def __post_init__(self):
        if self.lost_frames_before_new_keyframe < 1:
            raise ValueError("TrackerConfig.lost_frames_before_new_keyframe must be >= 1")
        if not 0 <= self.velocity_damping <= 1:
            raise ValueError(f"TrackerConfig.velocity_damping must be in [0, 1], got {self.velocity_damping}")


@dataclass
class EdgeConfig:
    """Pose-graph edges the loop adds and how their information is conditioned.

    The aligner's Gauss-Newton information treats every pixel as independent, which makes it
    ~100x overconfident (sigmas of ~10 um on 7-Scenes where the real error is mm): edges that
    confident make the loop closures powerless, and very large values break GTSAM's Sim(3) solve.
    So the covariance is inflated and floored: Sigma' = inflation * Sigma + diag(floor^2).
    """

    use_graph: bool = True  # False: no pose graph (keyframe poses are chained odometry)
    covisibility_keyframes: int = 3  # also align a new keyframe against this many earlier ones
    loop_closure: bool = True
    information_inflation: float = 1.0
    trans_sigma_floor_ratio: float = 0.004  # x keyframe median depth
    rot_sigma_floor_deg: float = 0.15
    # Monocular (Sim(3)): network depth is far less accurate than a sensor's, and information as
    # large as the sensor floors allow made GTSAM's Sim(3) iSAM2 solve indeterminate on KITTI.
    sim3_trans_sigma_floor_ratio: float = 0.02
    sim3_rot_sigma_floor_deg: float = 0.5
    # An edge with no alignment behind it (tracking loss, PoseNet-only): these sigmas.
    weak_trans_sigma_ratio: float = 0.05
    weak_rot_sigma_deg: float = 3.0
    posenet_trans_sigma_ratio: float = 0.02  # pose="posenet": odometry edges from PoseNet alone
    posenet_rot_sigma_deg: float = 1.0
    # Loop-closure verification: the alignment of the new keyframe against the candidate must pass
    # these (stricter than tracking: a wrong loop edge does more harm than a missing one).
    loop_min_inlier_ratio: float = 0.75
    loop_min_valid_ratio: float = 0.35
    loop_max_translation_ratio: float = 0.5  # |t_cand_new| / median depth: "the same place"
    # ... and the verifying alignment may move this far from its guess (x median depth, degrees)
    loop_align_max_change_ratio: float = 1.0
    loop_align_max_rotation_deg: float = 45.0
    # Covisibility edges are accepted with the tracking thresholds plus this overlap.
    covisibility_min_valid_ratio: float = 0.3
    # Sim(3) (monocular) edges: how keyframe depth units relate. "one": trust the network's scale
    # consistency (SC-Depth's claim; odometry edges carry scale 1 with odometry_scale_sigma, loops
    # move the scale, as in ORB-SLAM's Sim(3) graph). "depth_ratio": measured per edge (median ratio
    # of the two keyframes' depths where they overlap); with the networks trained here it was biased
    # (0.93-0.95 per keyframe on KITTI: the scale collapsed and iSAM2 became indeterminate).
    sim3_edge_scale: Literal["depth_ratio", "one"] = "one"
    sim3_scale_clamp: float = 1.25  # a measured ratio outside [1/c, c] is not believed (set to 1)


@dataclass
class DescriptorConfig:
    """Global descriptor for loop-closure candidates."""

    # "thumbnail": network-free (vo.loop_closure.thumbnail_descriptor), works in both modes;
    # "network": DepthNet's pooled encoder features (net mode only), centred by the mean of the
    # first ``network_calibration_keyframes`` keyframes (pooled ReLU features are all alike).
    # (with "network", loops.similarity_threshold defaults to NETWORK_DESCRIPTOR_DEFAULTS')
    kind: Literal["thumbnail", "network"] = "thumbnail"
    network_calibration_keyframes: int = 10


@dataclass
class NetModeConfig:
    """The networks (DepthNet for monocular ``--depth net``, PoseNet for pose "posenet"/"both").
    What else differs from sensor depth: ``MONOCULAR_DEFAULTS``."""

    checkpoint: str | None = None
    device: str = "auto"  # "auto": CUDA when available, else CPU (as every scvo command)
    threads: int | None = None  # torch threads (None: torch's default)
    # depth.DepthPredictor's backend and precision: "openvino" + "int8" quantises the convolutions
    # that read encoder features, calibrated on ``calibration_frames`` frames spread over the sequence (read once at the start;
    # DepthNet + PoseNet 0.39-0.40x the plain reference's time, depth within 0.1 %: benches/bench_depth.py)
    backend: Literal["torch", "onnxruntime", "openvino"] = "torch"
    precision: Literal["float32", "bfloat16", "float16", "int8"] = "float32"
    calibration_frames: int = 24


@dataclass
class OutputConfig:
    write_mesh: bool = True
    write_cloud: bool = True
    plots: bool = True
    # Final map: re-fuse every keyframe with the final optimised poses (the TSDF cannot
    # un-integrate, and poses move after loop closures). "live" fusion (for rerun, and for an
    # interrupted run's map) integrates keyframes ``live_delay_keyframes`` after their creation.
    live_fusion: Literal["auto", "on", "off"] = "auto"  # auto: on when rerun logging is on
    live_delay_keyframes: int = 5
    fusion_every_keyframes: int = 1  # fuse every N-th keyframe
    # trajectory.txt's live lines reach the file at most this long after each frame (0: every frame
    # is flushed; a flush cost ~1 ms per frame on the project's VM)
    trajectory_flush_s: float = 0.5
    map_eval: bool = True  # accuracy/completion vs scene_static.ply when the sequence has one
    map_eval_samples: int = 100_000
    map_eval_threshold: float = 0.05  # metres

    def __post_init__(self):
        if not self.trajectory_flush_s >= 0:
            raise ValueError(f"OutputConfig.trajectory_flush_s must be >= 0 seconds, got {self.trajectory_flush_s!r}")


@dataclass
class VOConfig:
    depth: DepthSource = "auto"
    pose: PoseSource = "auto"
    size: tuple[int, int] = (320, 256)  # processing size (W, H): the sequence is resized to it, K follows
    use_masks: bool = True  # moving-object masks (alignment and fusion)
    # Add the aligner's clustered residual outliers to the mask: the only cue for a mover walking
    # *away* (from the older view it looks like a disocclusion). Measured: synthetic 300 frames, 3
    # movers, ATE 30 cm without it, 0.04 cm with it; 7-Scenes (static) 2.98 vs 2.95 cm, 0.2 % masked.
    mask_residual_outliers: bool = True
    fusion: bool = True
    max_frames: int | None = None  # stop after this many frames
    # A sequence that states no intrinsics gets K from a field-of-view guess; the VO refuses it
    # unless this is on (``scvo run --guess-intrinsics``): a wrong K bends every pose.
    accept_guessed_intrinsics: bool = False
    read_threads: int = 1  # background threads decoding the next frames (0: read in the loop)
    keyframes: KeyframeConfig = field(default_factory=KeyframeConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    edges: EdgeConfig = field(default_factory=EdgeConfig)
    descriptor: DescriptorConfig = field(default_factory=DescriptorConfig)
    net: NetModeConfig = field(default_factory=NetModeConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
    align: AlignerConfig = field(default_factory=AlignerConfig)
    mask: DynamicMaskConfig = field(default_factory=DynamicMaskConfig)
    graph: PoseGraphConfig = field(default_factory=PoseGraphConfig)
    loops: LoopClosureConfig = field(default_factory=LoopClosureConfig)
    tsdf: FusionConfig = field(default_factory=FusionConfig)
    rerun: RerunLogConfig = field(default_factory=RerunLogConfig)
    # trajectory evaluation against ground truth, what ``scvo eval`` runs (align: MONOCULAR_DEFAULTS)
    eval: EvaluationConfig = field(default_factory=EvaluationConfig)
    mono: MonoConfig = field(default_factory=MonoConfig)  # pose "flow": flow + E/PnP, DepthNet scale

    def __post_init__(self):
        if self.depth not in ("auto", "sensor", "net"):
            raise ValueError(f"VOConfig.depth must be 'auto', 'sensor' or 'net', got {self.depth!r}")
        if self.pose not in ("auto", "posenet", "align", "both", "flow"):
            raise ValueError(f"VOConfig.pose must be 'auto', 'posenet', 'align', 'both' or 'flow', got {self.pose!r}")
        w, h = (int(v) for v in self.size)
        if w < 32 or h < 32:
            raise ValueError(f"VOConfig.size must be at least 32x32, got {w}x{h}")
        self.size = (w, h)
        if self.max_frames is not None and self.max_frames < 1:
            raise ValueError(f"VOConfig.max_frames must be >= 1, got {self.max_frames}")
        if self.read_threads < 0:
            raise ValueError(f"VOConfig.read_threads must be >= 0, got {self.read_threads}")
        check_finite(self, "VOConfig")

    def resolve(self, has_depth: bool, where: str = "the sequence", has_network: bool = False, **kw) -> "VOConfig":
        """``resolve(self, has_sensor_depth=has_depth, has_network=has_network, where=where, **kw)``."""
        return resolve(self, has_sensor_depth=has_depth, has_network=has_network, where=where, **kw)

    @property
    def monocular(self) -> bool:
        return self.depth == "net"

    @property
    def needs_network(self) -> bool:
        return self.depth == "net" or self.pose in ("posenet", "both") or self.descriptor.kind == "network"

    def check(self, has_network: bool = False) -> None:
        """Consistency between sections (a ValueError naming what to change); needs a resolved config."""
        has_network = has_network or self.net.checkpoint is not None
        if self.depth == "auto" or self.pose == "auto":
            raise ValueError("VOConfig: depth/pose 'auto' must be resolved first (VOConfig.resolve)")
        if self.align.method == "open3d" and self.depth == "net":
            raise ValueError("align.method 'open3d' needs depth for every frame: use it with depth 'sensor'")
        if self.needs_network and not has_network:
            what = "monocular mode (depth 'net')" if self.depth == "net" else f"pose '{self.pose}'"
            raise ValueError(f"{what} needs --checkpoint (a scvo checkpoint with DepthNet and PoseNet)")


# Settings that depend on the mode, applied by ``resolve`` to every key the user did not set.
MONOCULAR_DEFAULTS: dict[str, Any] = {
    "graph.use_sim3": True,  # monocular scale drifts: Sim(3) keyframes
    # Network depth is less view-consistent than a sensor's: a mover must disagree more.
    "mask.ddiff_threshold": 0.15,
    "align.direct.max_geometric_median": 0.08,  # the aligner's residual gate (only used if frames have depth)
    "eval.align": "sim3",  # a monocular trajectory has no metric scale
    # the map in units of the first keyframe's median (network) depth
    "tsdf.units": "median_depth",
    "tsdf.voxel_size": 0.015,
    "tsdf.depth_min": 0.05,
    "tsdf.depth_max": 3.0,
}
# Monocular: the depth range the aligner and the mask accept is the checkpoint's (ModelConfig
# min_depth / max_depth), given to ``resolve`` as ``network_depth_range``.
NETWORK_DEPTH_RANGE_KEYS = (("align.direct.min_depth", "mask.min_depth"), ("align.direct.max_depth", "mask.max_depth"))
# Pose "flow" (vo.mono): keyframe-to-keyframe edges come from the tracker's geometry; covisibility
# edges from photometric direct alignment on network depth pulled the graph (KITTI 07 0-59 smoke
# run: Sim(3) ATE 1.52 m with them, 0.54 m without; benches/exp_mono.py). Measured with the flow
# geometry instead (``MonoConfig.geometric_edges``, 2 earlier keyframes; KITTI 07 0-79 / 7-Scenes
# 0-199, weak checkpoints): off 0.538 m / 6.8 cm; full weight 0.658 m / 5.7 cm; length sigma
# 0.05 / 0.15 / 1.0 x median: 0.588 / 0.547 / 0.539 m and 6.6 / 6.6 / 7.4 cm. No setting is better
# on both, so they stay off; ``--set edges.covisibility_keyframes=2`` turns them on.
FLOW_DEFAULTS: dict[str, Any] = {
    "edges.covisibility_keyframes": 0,
    # A keyframe at least every 10 frames: more keyframes for the final bundle adjustment
    # (``MonoConfig.bundle``) to tie together. Tuning slices (7-Scenes 0-199, KITTI 07 0-79, adapted
    # models) with bundle adjustment (an earlier one-stage version, 5 px grid) at 60 / 20 / 15 / 10:
    # 4.05 / 3.41 / 3.41 / 2.70 cm and 0.123 / 0.123 / 0.123 / 0.138 m; without it, 10 frames gave
    # 5.99 cm and 0.322 m. The final version at 10: 3.14 cm and 0.138 m.
    "keyframes.max_frames": 10,
}
NETWORK_DESCRIPTOR_DEFAULTS: dict[str, Any] = {
    "loops.similarity_threshold": 0.5,  # DepthNet's centred encoder features are less alike than thumbnails
}


def resolve(
    cfg: VOConfig,
    *,
    has_sensor_depth: bool,
    has_network: bool = False,
    network_depth_range: tuple[float, float] | None = None,
    user_set: Collection[str] | None = None,
    where: str = "the sequence",
) -> VOConfig:
    """The configuration a run uses (pure: no I/O): "auto" depth and pose decided (``DepthSource``),
    the mode's settings (``MONOCULAR_DEFAULTS``, ``network_depth_range`` = the checkpoint's
    (min_depth, max_depth), ``NETWORK_DESCRIPTOR_DEFAULTS``) applied to every key not in
    ``user_set``, then checked for consistency (a ValueError naming what to change).

    ``has_network``: a predictor is given (or ``net.checkpoint`` is set). ``user_set``: the dotted
    keys the user set (``scvo run``: the --config file's keys, the options and --set); None: every
    key whose value differs from ``VOConfig()``'s. Resolving a resolved configuration again gives
    it back unchanged."""
    has_network = has_network or cfg.net.checkpoint is not None
    depth = cfg.depth
    if depth == "auto":
        if has_network:
            depth = "net"
        elif has_sensor_depth:
            depth = "sensor"
        else:
            raise ValueError(
                f"{where} has no depth maps: monocular mode needs --checkpoint (a scvo checkpoint), "
                "or give a sequence with depth for --depth sensor"
            )
    if depth == "sensor" and not has_sensor_depth:
        raise ValueError(f"{where} has no depth maps: --depth sensor needs RGB-D (use --depth net with --checkpoint)")
    pose = cfg.pose
    if pose == "auto":
        # monocular: the flow tracker (vo.mono), measured better than "both" with the same
        # checkpoints (benches/exp_mono.py: KITTI 07 Sim(3) ATE 1.14 vs 6.52 m, 7-Scenes 24.6 vs 33.1 cm)
        pose = "flow" if depth == "net" else "align"
    user = set(changed_keys(cfg) if user_set is None else user_set)
    mode: dict[str, Any] = {}
    if depth == "net":
        mode.update(MONOCULAR_DEFAULTS)
        if network_depth_range is not None:
            for keys, value in zip(NETWORK_DEPTH_RANGE_KEYS, network_depth_range):
                mode.update({k: float(value) for k in keys})
    if pose == "flow":
        mode.update(FLOW_DEFAULTS)
    if cfg.descriptor.kind == "network":
        mode.update(NETWORK_DESCRIPTOR_DEFAULTS)
    mode = {k: v for k, v in mode.items() if not _is_set(k, user)}
    out = apply_overrides(cfg, {"depth": depth, "pose": pose, **mode})
    out.check(has_network)
    return out


def _is_set(key: str, user: set[str]) -> bool:
    """The user set ``key`` or a section holding it (``tsdf`` as a whole)."""
    parts = key.split(".")
    return any(".".join(parts[:i]) in user for i in range(1, len(parts) + 1))


def flat_keys(data: Mapping, prefix: str = "") -> dict[str, Any]:
    """{"a": {"b": 1}} -> {"a.b": 1} (leaves only)."""
    out: dict[str, Any] = {}
    for k, v in data.items():
        if isinstance(v, Mapping) and v:
            out.update(flat_keys(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def changed_keys(cfg: VOConfig, base: VOConfig | None = None) -> set[str]:
    """Dotted keys whose value differs from ``base`` (default ``VOConfig()``)."""
    a = flat_keys(config_to_dict(cfg))
    b = flat_keys(config_to_dict(base if base is not None else VOConfig()))
    return {k for k, v in a.items() if b.get(k, _MISSING) != v}


_MISSING = object()


def check_finite(cfg: Any, where: str) -> None:
    """Every float in a (nested) dataclass config is finite: a ValueError naming the key otherwise
    (NaN passes every ``<=`` check, so a ``--set x=.nan`` would otherwise be accepted)."""
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        name = f"{where}.{f.name}"
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            check_finite(v, name)
        elif isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{name} must be a finite number, got {v}")
        elif isinstance(v, (tuple, list)):
            for i, x in enumerate(v):
                if isinstance(x, float) and not math.isfinite(x):
                    raise ValueError(f"{name}[{i}] must be a finite number, got {x}")


def load_vo_config(path: str | os.PathLike) -> VOConfig:
    """A YAML file (e.g. a previous run's config.yaml) -> VOConfig; unknown keys are errors."""
    return load_config(VOConfig, path)


def config_file_keys(path: str | os.PathLike) -> set[str]:
    """The dotted keys a YAML config file sets (what ``resolve`` must not override)."""
    import yaml

    try:
        data = yaml.safe_load(open(path).read()) or {}
    except (OSError, yaml.YAMLError):
        return set()  # load_vo_config reports the problem
    return set(flat_keys(data)) if isinstance(data, Mapping) else set()
