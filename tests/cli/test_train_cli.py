"""`scvo train` and `scvo eval-depth` end to end at tiny resolution: flags -> config, resume, JSON
keys, figure, one-line errors (exit 2) and the divergence exit code (3)."""

from __future__ import annotations

import json

import pytest
import yaml

from scvo.cli import main


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory):
    from sequences.synth import SynthConfig, generate_sequence

    out = tmp_path_factory.mktemp("synth_cli") / "seq"
    generate_sequence(out, SynthConfig(frames=10, width=96, height=80, movers=2, seed=6), progress=False)
    return out


def _common(seq, tmp_path):
    return ["--data", str(seq), "--size", "64x64", "--batch-size", "2", "--workers", "0", "--device", "cpu",
            "--pseudo-depth", "synthetic", "--compute-pseudo-depth", "--cache-dir", str(tmp_path / "cache"),
            "--val-split", "range", "--set", "data.val_fraction=0.3", "--set", "data.static_filter.measure=none",
            "--set", "loss.ern_num_anchors=300", "--quiet"]


def test_flags_map_to_config(tmp_path, capsys):
    argv = ["train", "--data", "a", "b", "--out", str(tmp_path / "r"), "--mode", "v3", "--no-drr", "--random-sampling",
            "--old-ranking-loss", "--no-lsr", "--smoothness-instead-of-normal", "--size", "96x64", "--seed", "5",
            "--lr", "2e-4", "--iterations", "7", "--set", "loss.geometry_weight=0.1", "--set", "optim.betas=[0.8, 0.9]",
            "--rerun", "save", str(tmp_path / "t.rrd"), "--print-config"]
    assert main(argv) == 0
    cfg = yaml.safe_load(capsys.readouterr().out)
    assert [s["path"] for s in cfg["data"]["sequences"]] == ["a", "b"]
    assert (cfg["loss"]["drr"], cfg["loss"]["lsr"]) == (False, False)
    assert cfg["loss"]["drr_random_sampling"] and cfg["loss"]["old_ranking_loss"]
    assert cfg["loss"]["lsr_smoothness_instead_of_normal"] and cfg["loss"]["geometry_weight"] == 0.1
    assert (cfg["model"]["width"], cfg["model"]["height"], cfg["data"]["width"], cfg["data"]["height"]) == (96, 64, 96, 64)
    assert cfg["optim"]["seed"] == cfg["data"]["seed"] == 5 and cfg["optim"]["lr"] == 2e-4
    assert cfg["optim"]["iterations"] == 7 and cfg["optim"]["betas"] == [0.8, 0.9]
    assert cfg["log"]["rerun"] == str(tmp_path / "t.rrd")


@pytest.mark.parametrize("flags", [["--preset", "kitti"], ["--set", "data.preset=kitti"], ["--set", "preset=KITTI"]])
def test_size_presets_from_the_command_line(tmp_path, capsys, flags):
    """The README's `--set data.preset=kitti` works, as does --preset; the help's list is the library's."""
    from training.data.config import PRESETS

    from scvo.cli.train import _PRESETS

    assert set(_PRESETS) == set(PRESETS)
    assert main(["train", "--data", "a", "--out", str(tmp_path / "r"), *flags, "--print-config"]) == 0
    cfg = yaml.safe_load(capsys.readouterr().out)
    assert (cfg["model"]["width"], cfg["model"]["height"]) == PRESETS["kitti"] == (cfg["data"]["width"], cfg["data"]["height"])
    assert main(["train", "--data", "a", "--out", str(tmp_path / "r"), "--size", "64x64", "--preset", "tum"]) == 2
    assert "give one" in capsys.readouterr().err


def test_train_resume_and_eval_depth(synth_dir, tmp_path, capsys):
    run = tmp_path / "run"
    base = ["train", "--out", str(run), *_common(synth_dir, tmp_path), "--val-every", "2", "--checkpoint-every", "2"]
    assert main([*base, "--iterations", "2"]) == 0
    assert "to iteration 2" in capsys.readouterr().out
    # the saved config.yaml is a valid --config; --resume may extend the run
    assert main(["train", "--out", str(run), "--resume", "--iterations", "4", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "to iteration 4" in out and "best.ckpt" in out

    fig, js = tmp_path / "fig.png", tmp_path / "m.json"
    assert main(["eval-depth", str(run / "best.ckpt"), str(synth_dir), "--json", "--frames", "0:6", "--figure", str(fig),
                 "--figure-frames", "2", "--output", str(js), "--device", "cpu", "--quiet"]) == 0
    printed = json.loads(capsys.readouterr().out)
    keys = {"abs_rel", "sq_rel", "rms", "rms_log", "a1", "a2", "a3"}
    assert keys <= set(printed) and keys <= set(printed["dynamic"]) and keys <= set(printed["static"])
    assert printed["num_images"] == 6 and printed["max_depth"] == 10.0
    assert fig.stat().st_size > 10_000
    assert len(json.loads(js.read_text())["per_frame"]) == 6

    assert main(["eval-depth", str(run / "last.ckpt"), str(synth_dir), "--frames", "1,3", "--quiet", "--device", "cpu"]) == 0
    table = capsys.readouterr().out
    assert "abs_rel" in table and "dynamic" in table and "static" in table


def test_eval_depth_on_real_7scenes(shared_data, tmp_path, capsys):
    import torch

    from depth import DepthNet, ModelConfig, PoseNet, save_checkpoint

    cfg = ModelConfig(width=64, height=64)
    torch.manual_seed(0)
    ckpt = save_checkpoint(tmp_path / "untrained.ckpt", DepthNet(cfg), PoseNet(cfg))
    seq = shared_data / "7scenes_redkitchen_0-499"
    assert main(["eval-depth", str(ckpt), str(seq), "--frames", "400:500:50", "--json", "--quiet", "--device", "cpu"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["num_images"] == 2 and "dynamic" not in m and 0 < m["abs_rel"] < 2 and 0 <= m["a1"] <= 1


@pytest.mark.parametrize(
    "extra, message",
    [
        ([], "no training data"),
        (["--data", "{tmp}", "--set", "optim.bogus=1"], "unknown config key 'optim.bogus'"),
        (["--data", "{tmp}", "--size", "65x64"], "not a positive multiple of 32"),
        (["--data", "{tmp}", "--set", "noequals"], "expected KEY=VALUE"),
        (["--resume"], "last.ckpt not found"),
        (["--data", "{tmp}", "--rerun", "spawn"], "--rerun: expected"),
        (["--data", "x"], "x: no such file or folder"),
        (["--data", "{tmp}", "--preset", "huge"], "unknown size preset 'huge'"),
        (["--data", "{tmp}", "--set", "data.preset=huge"], "--set data.preset: unknown size preset 'huge'"),
    ],
)
def test_errors_are_one_line_exit_2(tmp_path, capsys, extra, message):
    extra = [e.replace("{tmp}", str(tmp_path)) for e in extra]
    assert main(["train", "--out", str(tmp_path / "r"), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("scvo: error:") and message in err and "\n" not in err


def test_eval_depth_errors(tmp_path, capsys, synth_dir):
    assert main(["eval-depth", str(tmp_path / "missing.ckpt"), str(synth_dir)]) == 2
    assert "checkpoint file not found" in capsys.readouterr().err


def test_diverging_loss_exits_3(synth_dir, tmp_path, capsys, monkeypatch):
    import training.trainer as trainer_mod

    real = trainer_mod.compute_objective

    def poisoned(*args, **kwargs):
        out = real(*args, **kwargs)
        out.terms["photo"] = out.terms["photo"] * float("inf")
        out.total = out.total + out.terms["photo"]
        return out

    monkeypatch.setattr(trainer_mod, "compute_objective", poisoned)
    code = main(["train", "--out", str(tmp_path / "run"), *_common(synth_dir, tmp_path), "--iterations", "2"])
    assert code == 3
    err = capsys.readouterr().err
    assert "scvo: error: training stopped at iteration 1: non-finite loss term total, loss term photo" in err
    assert not (tmp_path / "run" / "last.ckpt").exists()
