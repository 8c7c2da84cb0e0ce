"""`scvo run` and `scvo demo`: outputs, options, rerun recording, Ctrl-C, and every user error as one
line `scvo: error: ...` with exit code 2."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from scvo.cli import main
from sequences import read_tum_trajectory
from sequences.synth import SynthConfig, generate_sequence

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli_synth") / "seq"
    generate_sequence(out, SynthConfig(frames=40, width=128, height=96, movers=1, seed=1), progress=False)
    return out


@pytest.fixture(scope="module")
def long_synth(tmp_path_factory):
    """Long enough that a signal sent once the live trajectory shows frames still finds the loop
    running (the 40-frame sequence can be done by then on a fast machine)."""
    out = tmp_path_factory.mktemp("cli_synth_long") / "seq"
    generate_sequence(out, SynthConfig(frames=LONG_FRAMES, width=128, height=96, movers=1, seed=1), progress=False)
    return out


LONG_FRAMES = 300


def read_rrd_entities(path) -> dict[str, set[str]]:
    """{entity path: timeline names} of a saved recording, read back with rerun's RrdReader."""
    import rerun.chunk as rc

    out: dict[str, set[str]] = {}
    for chunk in rc.RrdReader(path).stream().to_chunks():
        names = set(chunk.to_record_batch().schema.names)
        out.setdefault(chunk.entity_path, set()).update(n for n in ("frame", "time") if n in names)
    return out


def error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert err, "expected an error message"
    return err[-1]


def test_run_writes_outputs_and_a_rerun_recording(synth, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("CI", "1")  # no rerun analytics
    out = tmp_path / "run"
    rrd = tmp_path / "run.rrd"
    rc = main(["run", str(synth), "--out", str(out), "--frames", "12", "--size", "128x96", "--quiet",
               "--rerun", "save", str(rrd), "--set", "keyframes.max_frames=5"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "ATE RMSE" in printed and "12 frames" in printed
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames"] == 12 and m["frames_tracked"] == 12 and m["keyframes"] >= 3
    assert m["ate"]["rmse"] < 0.02 and m["mode"]["rerun"].startswith("save")
    assert len(read_tum_trajectory(out / "trajectory.txt")) == 12
    for name in ("keyframes.txt", "mesh.ply", "cloud.ply", "config.yaml", "graph.json", "trajectory.png"):
        assert (out / name).is_file(), name
    assert rrd.is_file() and rrd.stat().st_size > 10_000
    entities = read_rrd_entities(rrd)
    for path in ("/world/camera", "/world/camera/image", "/world/camera/image/depth", "/world/camera/image/mask",
                 "/world/trajectory/estimated", "/world/trajectory/ground_truth", "/world/graph/keyframes",
                 "/world/graph/odometry", "/world/map", "/timings/align", "/log"):
        assert path in entities, path
    assert {"frame", "time"} <= entities["/world/camera"]  # both timelines
    assert "logging" in m["timings_ms"]
    # the saved config reproduces the run's settings; --set went into it
    cfg_text = (out / "config.yaml").read_text()
    assert "max_frames: 5" in cfg_text and "depth: sensor" in cfg_text


def test_config_file_and_overrides_compose(synth, tmp_path, capsys):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("keyframes:\n  max_frames: 3\nfusion: false\n")
    out = tmp_path / "run"
    assert main(["run", str(synth), "--out", str(out), "--frames", "8", "--quiet", "--config", str(cfg),
                 "--set", "keyframes.min_frames=1", "--no-loops"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["keyframes"] >= 3 and not m["mode"]["loop_closure"]
    assert not (out / "mesh.ply").exists()  # fusion off from the file


def test_open3d_aligner_option(synth, tmp_path, capsys):
    out = tmp_path / "o3d"
    assert main(["run", str(synth), "--out", str(out), "--frames", "6", "--quiet", "--aligner", "open3d", "--no-fusion"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["mode"]["aligner"] == "open3d" and m["frames_tracked"] == 6 and m["ate"]["rmse"] < 0.03


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--checkpoint", "/nonexistent/model.ckpt"], "checkpoint file not found"),
        # (--depth net without --checkpoint adapts the shipped model: scvo.workflows, tests/training/test_adapt.py)
        (["--pose", "posenet"], "pose 'posenet' needs --checkpoint"),
        (["--set", "keyframes.no_such_key=1"], "unknown config key"),
        (["--set", "novalue"], "expected KEY=VALUE"),
        (["--rerun", "save"], "--rerun save needs exactly one FILE"),
        (["--frames", "0"], "--frames: must be at least 1"),
        (["--set", "pose=sideways"], "pose"),
        (["--checkpoint", "CKPT", "--precision", "int8"], "precision='int8' needs backend='openvino'"),
    ],
)
def test_user_errors_are_one_line_exit_2(synth, tmp_path, capsys, extra, message):
    if "CKPT" in extra:
        import torch

        from depth import DepthNet, ModelConfig, PoseNet, save_checkpoint

        torch.manual_seed(0)
        mc = ModelConfig(width=64, height=48, num_scales=1)
        ckpt = save_checkpoint(tmp_path / "rand.ckpt", DepthNet(mc), PoseNet(mc))
        extra = [str(ckpt) if a == "CKPT" else a for a in extra]
    rc = main(["run", str(synth), "--out", str(tmp_path / "o"), "--quiet", *extra])
    assert rc == 2
    line = error_line(capsys)
    assert line.startswith("scvo: error:") and message in line


def test_corrupt_checkpoint_is_a_clear_error(synth, tmp_path, capsys):
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(b"not a checkpoint at all")
    assert main(["run", str(synth), "--checkpoint", str(bad), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    line = error_line(capsys)
    assert str(bad) in line and "checkpoint" in line
    assert not (tmp_path / "o").exists()  # nothing written before the checkpoint is known good


def _rgb_folder(tmp_path, n=4):
    """An image folder with no depth and no intrinsics (frames of the synthetic sequence)."""
    folder = tmp_path / "images"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(n):
        cv2.imwrite(str(folder / f"{i:04d}.png"), rng.integers(0, 255, (96, 128, 3), dtype=np.uint8))
    return folder


def test_monocular_without_checkpoint_is_a_clear_error(tmp_path, capsys):
    folder = _rgb_folder(tmp_path)
    assert main(["run", str(folder), "--out", str(tmp_path / "o"), "--quiet", "--guess-intrinsics"]) == 2
    line = error_line(capsys)
    # no depth and no checkpoint: the shipped model is adapted to the frames (scvo.workflows); four
    # random images cannot be adapted to, which is said in one line naming --checkpoint
    assert line.startswith("scvo: error:") and "--checkpoint" in line


def test_missing_intrinsics_is_a_clear_error(tmp_path, capsys):
    folder = _rgb_folder(tmp_path)
    assert main(["run", str(folder), "--out", str(tmp_path / "o"), "--quiet", "--depth", "net",
                 "--checkpoint", str(tmp_path / "any.ckpt")]) == 2
    line = error_line(capsys)
    assert "no intrinsics" in line and "--intrinsics" in line and "--guess-intrinsics" in line


@pytest.mark.filterwarnings("ignore:skipping unreadable frame")
def test_unreadable_frame_is_a_clear_error(synth, tmp_path, capsys):
    seq = tmp_path / "broken"
    shutil.copytree(synth, seq)
    victim = sorted((seq / "rgb").iterdir())[3]
    victim.write_bytes(b"garbage")
    assert main(["run", str(seq), "--out", str(tmp_path / "o"), "--frames", "8", "--quiet"]) == 2
    assert victim.name in error_line(capsys)
    # the live trajectory is the valid prefix of what was tracked before the bad frame
    assert len(read_tum_trajectory(tmp_path / "o" / "trajectory.txt")) == 3
    # --skip-unreadable drops the frame and goes on
    assert main(["run", str(seq), "--out", str(tmp_path / "o2"), "--frames", "8", "--quiet", "--skip-unreadable"]) == 0
    assert json.loads((tmp_path / "o2" / "metrics.json").read_text())["frames"] == 7


def test_ctrl_c_finishes_the_outputs_and_exits_130(long_synth, tmp_path):
    out = tmp_path / "run"
    traj = out / "trajectory.txt"
    returncode, stdout, stderr = _run_and_signal(long_synth, out, signal.SIGINT)
    assert returncode == 130, stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["interrupted"] is True and 8 <= m["frames"] < LONG_FRAMES
    assert len(read_tum_trajectory(traj)) == m["frames"]
    assert "interrupted" in stdout


def test_demo_prints_ate_and_map_figures(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--frames", "10", "--size", "96x72", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "generated synthetic sequence" in out and "ATE RMSE" in out and "map: accuracy" in out
    assert (tmp_path / "run" / "metrics.json").is_file()
    # a second call reuses the sequence
    assert main(["demo", "--out", str(tmp_path), "--frames", "10", "--size", "96x72", "--quiet"]) == 0
    assert "reusing synthetic sequence" in capsys.readouterr().out


def test_monocular_on_a_real_video_with_a_random_checkpoint(shared_data, tmp_path, capsys):
    """Videos are sequences too (DAVIS clip, no intrinsics: --guess-intrinsics, no ground truth)."""
    import torch

    from depth import ModelConfig
    from depth.checkpoint import save_checkpoint
    from depth.depth_net import DepthNet
    from depth.pose_net import PoseNet

    torch.manual_seed(0)
    mc = ModelConfig(width=128, height=64, num_scales=1)
    ckpt = save_checkpoint(tmp_path / "rand.ckpt", DepthNet(mc), PoseNet(mc))
    video = shared_data / "davis_lady_running" / "lady-running.mp4"
    out = tmp_path / "run"
    assert main(["run", str(video), "--checkpoint", str(ckpt), "--out", str(out), "--frames", "5", "--size", "192x108",
                 "--guess-intrinsics", "--quiet", "--threads", "2"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames"] == 5 and m["mode"]["depth"] == "net" and "ate" not in m
    assert len(read_tum_trajectory(out / "trajectory.txt")) == 5
    assert (out / "trajectory.png").is_file()  # the estimate alone


# --- configuration as it ran, output folders, signals, full disks (issues 12, 13) -------------------


def test_help_states_the_library_defaults(capsys):
    """Defaults the help text names are those of the dataclasses (and of vo.config.resolve's rules)."""
    from vo.align import AlignerConfig
    from vo.config import NetModeConfig, VOConfig, resolve

    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"(default {NetModeConfig().device})" in text
    assert f"(default {AlignerConfig().method}," in text
    sensor = resolve(VOConfig(), has_sensor_depth=True)
    mono = resolve(VOConfig(), has_sensor_depth=False, has_network=True)
    assert f"(default: net with --checkpoint, else {sensor.depth})" in text and mono.depth == "net"
    assert f"(default: {mono.pose} with --depth net, else {sensor.pose})" in text


def test_nan_in_a_setting_is_refused(synth, tmp_path, capsys):
    rc = main(["run", str(synth), "--out", str(tmp_path / "o"), "--quiet", "--set", "keyframes.max_rotation_deg=.nan"])
    assert rc == 2
    line = error_line(capsys)
    assert line.startswith("scvo: error:") and "keyframes.max_rotation_deg" in line and "finite" in line
    assert not (tmp_path / "o").exists()


def test_an_earlier_run_is_never_overwritten_without_overwrite(synth, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(synth), "--out", str(out), "--frames", "4", "--quiet"]) == 0
    assert (out / "mesh.ply").is_file() and (out / "cloud.ply").is_file()
    assert "ms per frame by stage: " in capsys.readouterr().out  # the per-stage breakdown (issue 11)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    # a second run into the same folder is refused, and touches nothing
    assert main(["run", str(synth), "--out", str(out), "--frames", "6", "--quiet", "--no-fusion"]) == 2
    line = error_line(capsys)
    assert str(out) in line and "--overwrite" in line and "trajectory.txt" in line
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    # --overwrite removes the earlier outputs first: no mesh of the first run beside the second
    assert main(["run", str(synth), "--out", str(out), "--frames", "6", "--quiet", "--no-fusion", "--overwrite"]) == 0
    assert not (out / "mesh.ply").exists() and not (out / "cloud.ply").exists()
    assert json.loads((out / "metrics.json").read_text())["frames"] == 6
    assert len(read_tum_trajectory(out / "trajectory.txt")) == 6


def test_monocular_config_yaml_is_what_ran_and_keeps_what_the_user_set(synth, tmp_path):
    import torch

    from depth import ModelConfig
    from depth.checkpoint import save_checkpoint
    from depth.depth_net import DepthNet
    from depth.pose_net import PoseNet
    from vo.config import load_vo_config

    torch.manual_seed(0)
    mc = ModelConfig(width=64, height=64, num_scales=1, min_depth=0.2, max_depth=40.0)
    ckpt = save_checkpoint(tmp_path / "rand.ckpt", DepthNet(mc), PoseNet(mc))
    out = tmp_path / "run"
    assert main(["run", str(synth), "--checkpoint", str(ckpt), "--out", str(out), "--frames", "3", "--quiet",
                 "--threads", "1", "--no-fusion", "--set", "align.direct.max_geometric_median=0.05"]) == 0
    cfg = load_vo_config(out / "config.yaml")
    assert cfg.depth == "net" and cfg.graph.use_sim3 and cfg.eval.align == "sim3"
    assert cfg.align.direct.max_geometric_median == 0.05  # the user's value, not the mode's 0.08
    assert cfg.align.direct.max_depth == cfg.mask.max_depth == 40.0  # the checkpoint's depth range
    assert json.loads((out / "metrics.json").read_text())["mode"]["pose_graph"] == "sim3"


def _run_and_signal(synth, out, sig):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "scvo", "run", str(synth), "--out", str(out), "--quiet"],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    traj = out / "trajectory.txt"
    deadline = time.time() + 120
    while time.time() < deadline:
        if traj.is_file() and len(traj.read_text().splitlines()) >= 2 + 8:
            break
        if proc.poll() is not None:
            pytest.fail(f"scvo run ended before the signal: {proc.communicate()}")
        time.sleep(0.1)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=120)
    return proc.returncode, stdout, stderr


def test_sigterm_is_treated_like_ctrl_c_and_exits_143(long_synth, tmp_path):
    out = tmp_path / "run"
    rc, stdout, stderr = _run_and_signal(long_synth, out, signal.SIGTERM)
    assert rc == 143, stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["interrupted"] is True and m["interrupted_by"] == "SIGTERM" and 8 <= m["frames"] < LONG_FRAMES
    assert len(read_tum_trajectory(out / "trajectory.txt")) == m["frames"]
    assert len(read_tum_trajectory(out / "keyframes.txt")) == m["keyframes"] >= 1
    assert len(json.loads((out / "graph.json").read_text())["keyframes"]) == m["keyframes"]
    for name in ("mesh.ply", "cloud.ply", "config.yaml"):
        assert (out / name).stat().st_size > 0, name
    assert "interrupted by SIGTERM" in stdout and "Traceback" not in stderr


def test_a_full_disk_is_one_error_line_and_leaves_no_truncated_output(synth, tmpfs):
    """64 KiB (tests/cli/conftest.py's tmpfs): room for the config and the trajectories, not the map."""
    with tmpfs("64k") as disk:
        out = disk / "run"
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        proc = subprocess.run([sys.executable, "-m", "scvo", "run", str(synth), "--out", str(out), "--frames", "20",
                               "--quiet"], cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
        names = sorted(p.name for p in out.iterdir())
        from vo.config import load_vo_config

        load_vo_config(out / "config.yaml")  # what is there is complete
        n_traj = len(read_tum_trajectory(out / "trajectory.txt"))
    err = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2, proc.stderr
    assert len(err) == 1 and err[0].startswith("scvo: error:") and "no space left on device" in err[0], err
    assert "mesh.ply" in err[0]  # Open3D said "success" on a short file: the length check caught it
    assert "metrics.json" not in names  # the run did not finish: no metrics that look complete
    assert not [n for n in names if ".partial" in n or n.endswith(".tmp")], names
    assert "mesh.ply" not in names and "cloud.ply" not in names, names
    assert n_traj == 20  # a valid (final) trajectory
