"""Pose mode "flow" through the VO loop (a random checkpoint: no accuracy claim), its records and overlays."""

import json

import numpy as np
import pytest

from scvo_base.config import apply_overrides, load_config
from sequences import open_sequence
from sequences.synth import SynthConfig, generate_sequence
from vo.config import OutputConfig, VOConfig
from vo.pipeline import run_vo

SIZE = (160, 120)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    import torch

    from depth import ModelConfig
    from depth.checkpoint import save_checkpoint
    from depth.depth_net import DepthNet
    from depth.pose_net import PoseNet

    tmp = tmp_path_factory.mktemp("flowrun")
    generate_sequence(tmp / "seq", SynthConfig(frames=16, width=SIZE[0], height=SIZE[1], movers=1, seed=3), progress=False)
    torch.manual_seed(0)
    mc = ModelConfig(width=96, height=64, num_scales=1)
    ckpt = save_checkpoint(tmp / "rand.ckpt", DepthNet(mc), PoseNet(mc))
    cfg = VOConfig(size=SIZE, pose="flow", output=OutputConfig(map_eval=False, plots=False))
    cfg = apply_overrides(cfg, {"net.checkpoint": str(ckpt), "net.threads": 1, "mono.overlay_frames": 3})
    result = run_vo(open_sequence(tmp / "seq", load_depth=False), cfg, tmp / "out", progress=False)
    return result, tmp / "out"


def test_flow_mode_records_models_and_scales(run):
    result, out = run
    m = result.metrics
    assert m["mode"]["depth"] == "net" and m["mode"]["pose"] == "flow" and m["mode"]["pose_graph"] == "sim3"
    assert m["frames"] == 16 and np.all(np.isfinite(result.trajectory.T_world_cam))
    per = m["mono"]["per_frame"]
    assert [r["frame"] for r in per] == list(range(1, 16))  # every tracked frame, once
    assert set(m["mono"]["models"]) <= {"essential", "rotation_pnp", "pnp", "posenet", "constant_velocity"}
    assert sum(m["mono"]["models"].values()) == 15
    assert all(r["model"] for r in per)
    # the depth exponent each frame's keyframe depth was linearised with (1 until it is measured)
    assert per[0]["depth_exponent"] == 1.0 and all(1.0 <= r["depth_exponent"] <= 10.0 for r in per)
    assert m["mono"]["depth_exponent_final"] == per[-1]["depth_exponent"]
    assert m["edges"]["covisibility"] == 0  # FLOW_DEFAULTS
    assert json.loads((out / "metrics.json").read_text())["mono"]["models"] == m["mono"]["models"]
    assert load_config(VOConfig, out / "config.yaml").pose == "flow"


def test_flow_mode_writes_mask_overlays(run):
    import cv2

    result, out = run
    paths = result.metrics["mono"]["overlays"]
    assert len(paths) == 3
    for p in paths:
        img = cv2.imread(str(out / p))
        assert img is not None and img.shape[0] == SIZE[1] and img.shape[1] in (SIZE[0], 2 * SIZE[0])


def test_a_frame_without_geometry_makes_a_rescue_keyframe_and_counts_once(run, tmp_path):
    """One frame blanked (no texture, no flow): the previous frame becomes a keyframe ("rescue"),
    the blank frame is tracked again against it (still PoseNet), and it is counted once."""
    import shutil

    import cv2

    _, out = run
    src = out.parent / "seq"
    seq = tmp_path / "seq"
    shutil.copytree(src, seq)
    rgb = sorted((seq / "rgb").glob("*.png"))
    img = cv2.imread(str(rgb[8]))
    cv2.imwrite(str(rgb[8]), np.full_like(img, 128))
    cfg = load_config(VOConfig, out / "config.yaml")
    m = run_vo(open_sequence(seq, load_depth=False), cfg, tmp_path / "out", progress=False).metrics
    assert m["keyframe_reasons"].get("rescue", 0) >= 1
    per = m["mono"]["per_frame"]
    assert [r["frame"] for r in per] == list(range(1, 16))  # the re-tracked frame recorded once
    assert per[7]["model"] == "posenet"
    assert m["posenet_fallbacks"] == m["mono"]["models"]["posenet"] >= 1


def test_flow_mode_bundle_adjusts_the_keyframes(run):
    """The keyframes' tracks reach the final bundle adjustment and its outcome is recorded (with a
    random checkpoint it may find nothing to adjust; the record says which)."""
    result, out = run
    ba = result.metrics["mono"]["bundle_adjustment"]
    assert set(ba) >= {"applied", "reason", "landmarks", "observations", "outliers", "rms_px_before", "rms_px_after", "seconds"}
    assert ba["reason"] == "ok" if ba["applied"] else ba["reason"] in ("too_few_landmarks", "too_few_keyframes", "no_improvement")
    assert "bundle_adjustment" in result.metrics["timings_ms"]
    assert result.metrics["keyframes"] >= 2  # a keyframe at least every keyframes.max_frames (FLOW_DEFAULTS: 10) of 16 frames


def test_span_lengths_change_frames_between_keyframes_only(run, tmp_path):
    """``mono.scale.span_consistent`` rescales the steps of frames inside a keyframe span
    (``vo.mono.scale.span_step_factors``); the keyframes, and so the graph, stay as they are."""
    from sequences.trajectory import read_trajectory

    result, out = run
    cfg = load_config(VOConfig, out / "config.yaml")
    cfg = apply_overrides(cfg, {"mono.scale.span_consistent": False, "mono.overlay_frames": 0})
    seq_dir = out.parent / "seq"
    off = run_vo(open_sequence(seq_dir, load_depth=False), cfg, tmp_path / "off", progress=False)
    kf_on, kf_off = read_trajectory(out / "keyframes.txt"), read_trajectory(tmp_path / "off" / "keyframes.txt")
    np.testing.assert_allclose(kf_on.T_world_cam, kf_off.T_world_cam, atol=1e-9)
    is_kf = np.isin(np.round(result.trajectory.timestamps, 6), np.round(kf_on.timestamps, 6))
    moved = np.linalg.norm(result.trajectory.positions - off.trajectory.positions, axis=1)
    assert np.all(moved[is_kf] < 1e-9)
    assert moved[~is_kf].max() > 1e-6  # some span had essential-matrix frames to make consistent
    per = result.metrics["mono"]["per_frame"]
    factors = {r["frame"]: r["span_factor"] for r in per if r["span_factor"] is not None}
    assert factors and all(r["model"] == "essential" for r in per if r["frame"] in factors)
    assert all(r["span_factor"] is None for r in off.metrics["mono"]["per_frame"])
    # a frame whose step was rescaled moved; one that kept its length (factor 1 or none) did not
    moved_by_frame = dict(zip(range(len(moved)), moved))
    assert all(moved_by_frame[f] > 1e-9 for f, c in factors.items() if abs(c - 1) > 1e-3)
