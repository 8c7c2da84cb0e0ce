"""`scvo adapt` and monocular `scvo run` without --checkpoint, end to end at tiny sizes: the model
file, reuse, the intrinsics rule shared with `scvo run`, one-line errors that leave nothing behind,
and `scvo export --format ckpt`."""

from __future__ import annotations

import numpy as np
import pytest

from depth.checkpoint import load_checkpoint
from scvo.cli import main

FAST = ["--set", "data.static_filter.measure=none", "--threads", "1", "--device", "cpu", "--quiet"]


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory):
    from sequences.synth import SynthConfig, generate_sequence

    out = tmp_path_factory.mktemp("synth_adapt_cli") / "seq"
    cfg = SynthConfig(frames=12, width=96, height=80, movers=1, seed=7, camera_speed=0.8)  # moving: snippets pass the filter
    generate_sequence(out, cfg, progress=False)
    return out


@pytest.fixture(scope="module")
def video(synth_dir, tmp_path_factory):
    """The synthetic frames as an mp4 without intrinsics (what a user's phone video is)."""
    import cv2

    path = tmp_path_factory.mktemp("video") / "clip.mp4"
    frames = sorted((synth_dir / "rgb").glob("*.png"))
    first = cv2.imread(str(frames[0]))
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (first.shape[1], first.shape[0]))
    for f in frames:
        writer.write(cv2.imread(str(f)))
    writer.release()
    return path


def test_adapt_writes_a_model_and_reuses_it(synth_dir, tmp_path, capsys):
    out = tmp_path / "ad"
    argv = ["adapt", str(synth_dir), "--out", str(out), "--adapt-minutes", "0.05", "--checkpoint", "none",
            "--size", "64x64", "--batch-size", "2", *FAST]
    assert main(argv) == 0
    line = capsys.readouterr().out
    assert "adapted (v1, from random init, frame skip 1)" in line and str(out / "model.ckpt") in line
    ckpt = load_checkpoint(out / "model.ckpt")
    assert ckpt.model_config.width == 64 and ckpt.extra is None
    assert main(argv) == 0
    assert "reused" in capsys.readouterr().out

    # the inference file of any checkpoint, via export
    dst = tmp_path / "m8.ckpt"
    assert main(["export", str(out / "last.ckpt"), str(dst), "--format", "ckpt", "--weights", "int8"]) == 0
    assert "int8 weights" in capsys.readouterr().out
    assert load_checkpoint(dst).metadata["weights_encoding"] == "int8"
    assert main(["export", str(out / "last.ckpt"), str(dst), "--format", "ckpt"]) == 2
    assert "exists; pass --overwrite" in capsys.readouterr().err


def test_video_without_intrinsics_needs_the_guess_flag(video, tmp_path, capsys):
    out = tmp_path / "ad"
    assert main(["adapt", str(video), "--out", str(out), "--checkpoint", "none", *FAST]) == 2
    err = capsys.readouterr().err
    assert err.startswith("scvo: error: ") and "--guess-intrinsics" in err and err.count("\n") == 1
    assert not out.exists()
    # the same rule in scvo run
    assert main(["run", str(video), "--out", str(tmp_path / "run"), "--quiet"]) == 2
    assert "--guess-intrinsics" in capsys.readouterr().err


def test_too_few_moving_frames_says_what_to_do(synth_dir, tmp_path, capsys):
    out = tmp_path / "ad"
    assert main(["adapt", str(synth_dir), "--out", str(out), "--checkpoint", "none", "--size", "64x64",
                 "--batch-size", "64", *FAST]) == 2
    err = capsys.readouterr().err
    assert "too few moving frames to adapt to" in err and "--adapt-minutes 0" in err and err.count("\n") == 1
    assert not out.exists()


@pytest.mark.parametrize("bad, message", [
    (["--adapt-minutes", "0"], "minutes must be > 0"),
    (["--checkpoint", "/nonexistent/w.ckpt"], "warm-start checkpoint not found"),
    (["--set", "nonsense"], "KEY=VALUE"),
])
def test_bad_input_is_one_line_and_leaves_no_folder(synth_dir, tmp_path, capsys, bad, message):
    out = tmp_path / "ad"
    assert main(["adapt", str(synth_dir), "--out", str(out), *bad, *FAST]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not out.exists()


def test_run_without_checkpoint_adapts_the_shipped_model_and_says_so(video, tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["run", str(video), "--guess-intrinsics", "--out", str(out), "--adapt-minutes", "0.02",
               "--threads", "1", "--no-fusion", "--quiet"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "adapting a model to" in text and "running at the model's training size 160x128" in text
    model = load_checkpoint(out / "adapt" / "model.ckpt", build=False)
    assert model.metadata["warm_start"].endswith("scvo_default.ckpt")
    traj = np.loadtxt(out / "trajectory.txt", ndmin=2)
    assert len(traj) == 12
    # a second run (replacing the VO outputs) reuses the adapted model
    assert main(["run", str(video), "--guess-intrinsics", "--out", str(out), "--adapt-minutes", "0.02",
                 "--threads", "1", "--no-fusion", "--quiet", "--overwrite"]) == 0
    assert "reused the finished adaptation" in capsys.readouterr().out


def test_run_with_zero_minutes_uses_the_shipped_model_as_is(synth_dir, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", str(synth_dir), "--depth", "net", "--adapt-minutes", "0", "--size", "96x64", "--out", str(out),
                 "--threads", "1", "--no-fusion", "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "as is (no adaptation)" in text and "training size" not in text  # --size given: kept
    assert not (out / "adapt").exists()
    assert len(np.loadtxt(out / "trajectory.txt", ndmin=2)) == 12
