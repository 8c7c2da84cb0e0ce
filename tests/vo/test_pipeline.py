"""The VO loop end to end on tiny synthetic dynamic sequences made by the generator in tmp_path,
and on a slice of the real 7-Scenes excerpt: the known trajectory is recovered, every output is
written and valid, an interrupted run leaves a valid prefix, tracking loss is detected and recovered
from, the masks keep movers out of the map, loop closures reduce drift, monocular mode runs."""

import dataclasses
import json
import math

import numpy as np
import pytest

import vo  # noqa: F401  (sets OMP_WAIT_POLICY before torch/open3d load)
from scvo_base.config import apply_overrides, load_config
from sequences import open_sequence, read_tum_trajectory
from sequences.evaluation import evaluate_trajectory
from sequences.frame import Frame
from sequences.synth import SynthConfig, generate_sequence
from vo.config import OutputConfig, VOConfig
from vo.pipeline import run_vo

SIZE = (160, 120)
FAST_OUT = OutputConfig(map_eval=False, plots=False)


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    """40 frames, 160x120, two people walking through the view; the synthetic depth sensor's noise,
    quantisation and holes (the default depth_model)."""
    out = tmp_path_factory.mktemp("synth") / "seq"
    generate_sequence(out, SynthConfig(frames=40, width=SIZE[0], height=SIZE[1], movers=2, seed=0), progress=False)
    return out


@pytest.fixture(scope="module")
def masked_run(synth, tmp_path_factory):
    out = tmp_path_factory.mktemp("run_masked")
    return run_vo(open_sequence(synth), VOConfig(size=SIZE), out, progress=False), out


class Wrapped:
    """A Sequence whose frames pass through ``fix(frame) -> frame`` (garbage, drift, ...)."""

    def __init__(self, seq, fix):
        self.seq, self.fix = seq, fix

    def __getattr__(self, name):
        return getattr(self.seq, name)

    def __len__(self):
        return len(self.seq)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return Wrapped(self.seq[i], self.fix)
        return self.fix(self.seq[i])

    def __iter__(self):
        for f in self.seq:
            yield self.fix(f)

    def prefetch(self, threads=1, ahead=4):
        for f in self.seq.prefetch(threads, ahead):
            yield self.fix(f)


def test_recovers_the_synthetic_trajectory_and_writes_every_output(synth, masked_run):
    result, out = masked_run
    m = result.metrics
    seq = open_sequence(synth)
    assert not result.interrupted and m["frames"] == 40 and m["frames_tracked"] == 40 and m["frames_lost"] == 0
    # metres, SE(3)-aligned, movers walking through the view, sensor depth (measured 1.06 cm; < 1 cm on
    # the exact depth before the sensor model)
    assert m["ate"]["rmse"] < 0.02
    assert m["evaluation"]["matched"] == 40 and m["evaluation"]["align"] == "se3"
    # trajectory.txt: valid TUM, every frame, the sequence's stamps, finite, the optimised poses
    traj = read_tum_trajectory(out / "trajectory.txt")
    assert np.allclose(traj.timestamps, seq.timestamps, atol=1e-6)
    assert np.all(np.isfinite(traj.T_world_cam))
    assert np.allclose(traj.T_world_cam, result.trajectory.T_world_cam, atol=1e-6)
    kfs = read_tum_trajectory(out / "keyframes.txt")
    assert len(kfs) == m["keyframes"] >= 1
    graph = json.loads((out / "graph.json").read_text())
    assert [k["id"] for k in graph["keyframes"]] == list(range(m["keyframes"]))
    assert sum(e["kind"] == "odometry" for e in graph["edges"]) == m["keyframes"] - 1
    for name in ("mesh.ply", "cloud.ply", "trajectory.png", "config.yaml", "metrics.json"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for key in ("frames", "frames_tracked", "frames_lost", "fps", "fps_tracking", "timings_ms", "keyframes", "edges"):
        assert key in m, key
    assert {"align", "read", "fusion"} <= set(m["timings_ms"])
    assert m["fps"] > 0 and all(v >= 0 for v in m["timings_ms"].values())


def test_metrics_ate_equals_scvo_eval_json(masked_run, synth, capsys):
    from scvo.cli import main

    result, out = masked_run
    assert main(["eval", str(out / "trajectory.txt"), str(synth / "groundtruth.txt"), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    stored = json.loads((out / "metrics.json").read_text())
    assert stored["ate"] == pytest.approx(printed["ate"], rel=1e-9)
    assert stored["rpe"] == pytest.approx(printed["rpe"], rel=1e-9)


def test_config_is_saved_resolved_and_reloads(masked_run):
    from vo.config import load_vo_config

    result, out = masked_run
    cfg = load_vo_config(out / "config.yaml")
    assert cfg.depth == "sensor" and cfg.pose == "align" and cfg.size == SIZE


def test_masks_keep_movers_out_of_the_map(synth, masked_run, tmp_path):
    """Mover contamination of the fused map (share of map samples on the movers' swept surface,
    vo.map_eval) with the masks vs without; map accuracy against the static scene too."""
    result, _ = masked_run
    unmasked = run_vo(open_sequence(synth), VOConfig(size=SIZE, use_masks=False), tmp_path, progress=False)
    with_m, without = result.metrics["map"], unmasked.metrics["map"]
    assert with_m["mover_fraction"] < 0.5 * without["mover_fraction"]
    assert without["mover_fraction"] > 0.02  # the movers are really in the unmasked map
    assert with_m["accuracy_mean_cm"] < without["accuracy_mean_cm"]
    assert result.metrics["ate"]["rmse"] <= unmasked.metrics["ate"]["rmse"]


def test_interrupt_leaves_a_valid_prefix_and_metrics(synth, tmp_path):
    live_lines = []

    def hook(n):
        if n == 10:
            live = read_tum_trajectory(tmp_path / "trajectory.txt")  # the live prefix, before the end
            live_lines.append(len(live))
        if n == 15:
            raise KeyboardInterrupt

    # every line flushed at once, so the live file holds exactly the frames before the hook
    cfg = VOConfig(size=SIZE, output=dataclasses.replace(FAST_OUT, trajectory_flush_s=0.0))
    result = run_vo(open_sequence(synth), cfg, tmp_path, progress=False, on_frame=hook)
    assert live_lines == [10]
    assert result.interrupted
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["interrupted"] is True and m["frames"] == 15
    traj = read_tum_trajectory(tmp_path / "trajectory.txt")
    assert len(traj) == 15 and np.all(np.isfinite(traj.T_world_cam))
    assert m["ate"]["rmse"] < 0.03  # a sane prefix (measured 1.55 cm on sensor depth)
    assert (tmp_path / "mesh.ply").is_file()


def test_tracking_loss_is_detected_recovered_and_never_nan(shared_data, tmp_path):
    """Real 7-Scenes frames; frame 15 is noise, frames 30-32 too (a sustained loss: after two lost
    frames a new keyframe starts, re-anchored to the old ones by alignment)."""
    rng = np.random.default_rng(0)
    bad = {15, 30, 31, 32}

    def fix(f: Frame) -> Frame:
        if f.index in bad:
            f.image = rng.integers(0, 256, f.image.shape, dtype=np.uint8)
            f.depth = np.where(rng.random(f.depth.shape) < 0.5, rng.uniform(0.5, 5, f.depth.shape), 0).astype(np.float32)
        return f

    seq = Wrapped(open_sequence(shared_data / "7scenes_redkitchen_0-499", size=(320, 256), end=60), fix)
    result = run_vo(seq, VOConfig(fusion=False, output=FAST_OUT), tmp_path, progress=False)
    m = result.metrics
    assert m["frames"] == 60 and m["frames_lost"] >= 4
    assert {e["frame"] for e in m["lost_events"]} >= bad
    assert "lost" in m["keyframe_reasons"]  # 2 consecutive losses started a new keyframe
    traj = read_tum_trajectory(tmp_path / "trajectory.txt")
    assert len(traj) == 60 and np.all(np.isfinite(traj.T_world_cam))
    good = np.array([i for i in range(60) if i not in bad])
    ev = evaluate_trajectory(traj[good], seq.ground_truth)
    assert ev.ate.rmse < 0.02  # tracking resumed on the good frames
    assert ev.ate_errors[good > 33].max() < 0.04  # ... after the sustained loss too


def test_pose_graph_and_loop_closure_reduce_drift(tmp_path):
    """A camera turning a full circle in the synthetic room (staying within ~10 cm of its start, the
    mover kept out of view), with a depth scale that drifts like a warming sensor (5 % at mid-
    sequence, back to 1 at the end). Odometry drifts; the revisit is found by the descriptor,
    verified by alignment, and the loop edges pull the trajectory back."""
    seq_dir = tmp_path / "loop"
    generate_sequence(
        seq_dir,
        SynthConfig(frames=80, width=120, height=90, movers=1, seed=0, fps=8, camera_yaw_drift_deg_s=45,
                    camera_max_rotation_deg_s=60, camera_speed=0.1, camera_reach=0.1, mover_in_view=0.0),
        progress=False,
    )
    n = 80

    def drift(f: Frame) -> Frame:
        f.depth = (f.depth * math.exp(0.05 * math.sin(math.pi * f.index / n))).astype(np.float32)
        return f

    seq = Wrapped(open_sequence(seq_dir), drift)
    base = VOConfig(size=(120, 90), fusion=False, output=FAST_OUT)
    with_loops = run_vo(seq, base, tmp_path / "loops", progress=False).metrics
    no_loops = run_vo(seq, apply_overrides(base, {"edges.loop_closure": False}), tmp_path / "noloops", progress=False).metrics
    assert with_loops["edges"]["loop"] >= 1 and with_loops["loop_closures"]["accepted"] >= 1
    assert no_loops["edges"]["loop"] == 0
    assert with_loops["ate"]["rmse"] < 0.85 * no_loops["ate"]["rmse"]


def test_monocular_mode_runs_end_to_end_with_a_random_checkpoint(synth, tmp_path):
    """No accuracy claim (untrained networks): DepthNet on keyframes, PoseNet guesses, Sim(3) graph."""
    import torch

    from depth import ModelConfig
    from depth.checkpoint import save_checkpoint
    from depth.depth_net import DepthNet
    from depth.pose_net import PoseNet

    torch.manual_seed(0)
    mc = ModelConfig(width=96, height=64, num_scales=1)
    ckpt = save_checkpoint(tmp_path / "rand.ckpt", DepthNet(mc), PoseNet(mc))
    cfg = VOConfig(size=SIZE, max_frames=6)
    cfg = apply_overrides(cfg, {"net.checkpoint": str(ckpt), "net.threads": 2})
    seq = open_sequence(synth, load_depth=False)
    result = run_vo(seq, cfg, tmp_path / "out", progress=False)
    m = result.metrics
    assert m["mode"]["depth"] == "net" and m["mode"]["pose"] == "flow" and m["mode"]["pose_graph"] == "sim3"
    assert m["frames"] == 6 and np.all(np.isfinite(result.trajectory.T_world_cam))
    assert m["evaluation"]["align"] == "sim3"
    assert "depthnet" in m["timings_ms"] and "flow" in m["timings_ms"]  # pose "flow": PoseNet only as a fallback
    assert json.loads((tmp_path / "out" / "graph.json").read_text())["sim3"] is True
    assert load_config(VOConfig, tmp_path / "out" / "config.yaml").net.checkpoint == str(ckpt)


def test_monocular_mode_with_the_int8_openvino_backend(synth, tmp_path):
    """net.backend=openvino, net.precision=int8: the predictor calibrates on frames spread over the
    sequence itself and the run is saved with those settings."""
    pytest.importorskip("openvino")
    pytest.importorskip("nncf")
    import torch

    from depth import ModelConfig
    from depth.checkpoint import save_checkpoint
    from depth.depth_net import DepthNet
    from depth.pose_net import PoseNet
    torch.manual_seed(0)
    mc = ModelConfig(width=96, height=64, num_scales=1)
    ckpt = save_checkpoint(tmp_path / "rand.ckpt", DepthNet(mc), PoseNet(mc))
    seq = open_sequence(synth, load_depth=False)
    images = seq.spread_images(4)
    np.testing.assert_array_equal(images[-1], seq[len(seq) - 1].image)  # first to last
    assert images.shape == (4, *seq[0].image.shape)
    with pytest.raises(ValueError, match="calibration_frames must be >= 2"):
        run_vo(seq, apply_overrides(VOConfig(size=SIZE, max_frames=2), {
            "net.checkpoint": str(ckpt), "net.backend": "openvino", "net.precision": "int8",
            "net.calibration_frames": 1}), tmp_path / "bad", progress=False)
    cfg = apply_overrides(VOConfig(size=SIZE, max_frames=5), {
        "net.checkpoint": str(ckpt), "net.threads": 2, "net.backend": "openvino", "net.precision": "int8",
        "net.calibration_frames": 4})
    result = run_vo(seq, cfg, tmp_path / "out", progress=False)
    assert result.metrics["frames"] == 5 and np.all(np.isfinite(result.trajectory.T_world_cam))
    saved = load_config(VOConfig, tmp_path / "out" / "config.yaml").net
    assert (saved.backend, saved.precision, saved.calibration_frames) == ("openvino", "int8", 4)


def test_real_7scenes_slice(shared_data, tmp_path):
    """The first 100 real 7-Scenes frames at 320x256, sensor depth registered to RGB (the full
    500-frame comparison with Open3D's chained odometry is benches/exp_vo.py's)."""
    seq = open_sequence(shared_data / "7scenes_redkitchen_0-499", size=(320, 256), end=100)
    result = run_vo(seq, VOConfig(fusion=False, output=FAST_OUT), tmp_path, progress=False)
    m = result.metrics
    assert m["frames_lost"] == 0 and m["keyframes"] >= 2 and m["edges"]["covisibility"] >= 1
    assert m["ate"]["rmse"] < 0.025
    # drift over 10 frames (the GT jitters at the mm level frame to frame)
    ev = evaluate_trajectory(read_tum_trajectory(tmp_path / "trajectory.txt"), seq.ground_truth, rpe_delta=10)
    assert ev.rpe_trans.rmse < 0.02 and ev.rpe_rot_deg.rmse < 1.0


def test_open3d_frame_to_model_baseline_tracks_real_frames(shared_data):
    """benches/exp_vo.py's frame-to-model baseline (Open3D's dense SLAM model) is wired the right
    way round: on 40 real 7-Scenes frames it follows the ground truth to about a centimetre (0.6 cm
    here; with the step inverted, T @ inv(step), Open3D loses the track and raises)."""
    from benches.exp_vo import open3d_frame_to_model

    seq = open_sequence(shared_data / "7scenes_redkitchen_0-499", size=(320, 256), end=40)
    traj, ms = open3d_frame_to_model(seq)
    assert traj.T_world_cam.shape == (40, 4, 4) and ms > 0
    assert evaluate_trajectory(traj, seq.ground_truth).ate.rmse < 0.015


def test_final_fusion_runs_on_its_own_from_a_finished_run(synth, masked_run):
    """vo.fuse_keyframes rebuilds the map from the run's keyframe records, the optimised keyframe
    poses as written (keyframes.txt, graph.json scales) and the sequence's frames: the mesh.ply the
    run wrote, up to the poses' text precision."""
    import open3d as o3d

    from vo import fuse_keyframes
    from vo.config import VOConfig

    result, out = masked_run
    seq = open_sequence(synth)
    kfs = read_tum_trajectory(out / "keyframes.txt")
    graph = json.loads((out / "graph.json").read_text())
    poses = {r.kf_id: T for r, T in zip(result.keyframes, kfs.T_world_cam)}
    scales = {k["id"]: k["scale"] for k in graph["keyframes"]}
    frames = {r.kf_id: seq[r.frame_index] for r in result.keyframes}
    mesh, fusion, n = fuse_keyframes(result.keyframes, poses, scales, seq[0].K,
                                     lambda i: (frames[i].image, frames[i].depth), VOConfig().tsdf)
    written = o3d.io.read_triangle_mesh(str(out / "mesh.ply"))
    assert n == len(result.keyframes) == result.metrics["fused_keyframes"]
    assert len(mesh.triangles) == pytest.approx(len(written.triangles), rel=0.01)
    a, b = np.asarray(mesh.vertices), np.asarray(written.vertices)
    assert np.allclose(a.mean(0), b.mean(0), atol=1e-3) and np.allclose(a.min(0), b.min(0), atol=0.02)


def test_sigterm_stops_at_a_frame_boundary_like_ctrl_c(synth, tmp_path):
    """SIGTERM (timeout, docker, Slurm) is deferred to the next frame, the outputs are written, the
    result says which signal came, and the previous handler is back afterwards."""
    import os
    import signal

    before = signal.getsignal(signal.SIGTERM)

    def hook(n):
        if n == 5:
            os.kill(os.getpid(), signal.SIGTERM)

    cfg = VOConfig(size=SIZE, fusion=False, output=FAST_OUT)
    result = run_vo(open_sequence(synth), cfg, tmp_path, progress=False, on_frame=hook)
    assert result.interrupted and result.signal == "SIGTERM"
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["interrupted"] is True and m["interrupted_by"] == "SIGTERM" and 5 <= m["frames"] <= 6
    assert len(read_tum_trajectory(tmp_path / "keyframes.txt")) == m["keyframes"]
    assert signal.getsignal(signal.SIGTERM) == before
