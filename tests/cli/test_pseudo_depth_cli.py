"""`scvo pseudo-depth`: caches a teacher's output in the user cache or --cache-dir (never the input), skips what
is done, and turns bad input into one line and exit code 2."""

import warnings

import numpy as np
import pytest
import torch

from scvo.cli import main


@pytest.fixture(scope="module")
def synth_seq(tmp_path_factory):
    from sequences.synth import SynthConfig, generate_sequence

    out = tmp_path_factory.mktemp("synth") / "room"
    generate_sequence(out, SynthConfig(frames=10, width=96, height=64, movers=1, seed=1), progress=False)
    return out


def test_synthetic_teacher_in_the_user_cache(synth_seq, capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("SCVO_CACHE_DIR", str(tmp_path / "user"))
    assert main(["pseudo-depth", str(synth_seq), "--teacher", "synthetic", "--quiet"]) == 0
    out = capsys.readouterr().out
    (cache,) = (tmp_path / "user" / "pseudo_depth").glob("room-*/synthetic")
    assert not (synth_seq / "pseudo_depth_cache").exists()  # nothing written into the input
    assert "10 frames computed, 0 already cached" in out and str(cache) in out
    stored = np.load(cache / "0.033333.npy")
    assert stored.dtype == np.float16 and stored.shape == (64, 96)
    raw = np.load(synth_seq / "pseudo_depth" / "0.033333.npy")
    np.testing.assert_allclose(stored.astype(np.float32), raw / np.median(raw), rtol=2e-3)
    assert main(["pseudo-depth", str(synth_seq), "--teacher", "synthetic", "--quiet"]) == 0
    assert "0 frames computed, 10 already cached" in capsys.readouterr().out


def test_model_teacher_with_options(synth_seq, tmp_path, capsys):
    class Disparity(torch.nn.Module):
        def forward(self, x):
            return torch.sigmoid(x[:, :1]) + 0.5

    model = tmp_path / "disp.pt"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.jit.trace(Disparity(), torch.rand(1, 3, 32, 32)).save(str(model))
    args = ["pseudo-depth", str(synth_seq), "--teacher", f"torchscript:{model}", "--kind", "disparity",
            "--input-size", "64x32", "--mean", "0,0,0", "--std", "1,1,1", "--storage-size", "48x32",
            "--cache-dir", str(tmp_path / "pd"), "--name", "mine", "--quiet"]
    assert main(args) == 0
    assert "teacher mine: 10 frames computed" in capsys.readouterr().out
    dirs = list((tmp_path / "pd").glob("room-*/mine"))
    assert len(dirs) == 1
    stored = np.load(dirs[0] / "0.000000.npy")
    assert stored.shape == (32, 48) and stored.min() > 0
    import json

    settings = json.loads((dirs[0] / "manifest.json").read_text())["settings"]
    assert settings["kind"] == "disparity" and settings["input_size"] == [64, 32] and settings["mean"] == [0, 0, 0]
    # asking for other settings in the same cache is refused until --overwrite
    assert main(args[:5] + ["depth"] + args[6:]) == 2
    assert "different settings" in capsys.readouterr().err
    assert main(args[:5] + ["depth"] + args[6:] + ["--overwrite"]) == 0


@pytest.mark.parametrize(
    "argv,message",
    [
        (["--teacher", "midas"], "unknown teacher 'midas'"),
        (["--teacher", "onnx"], "needs a path"),
        (["--teacher", "onnx:/nonexistent/m.onnx"], "teacher model file /nonexistent/m.onnx not found"),
        (["--teacher", "folder:/nonexistent/maps"], "pseudo-depth folder /nonexistent/maps does not exist"),
        (["--teacher", "synthetic", "--input-size", "big"], "--input-size: expected WxH"),
        (["--teacher", "synthetic", "--mean", "1,2"], "--mean: expected three numbers"),
    ],
)
def test_bad_input_is_one_line_exit_2(synth_seq, tmp_path, capsys, argv, message):
    rc = main(["pseudo-depth", str(synth_seq), "--cache-dir", str(tmp_path), "--quiet", *argv])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("scvo: error: ") and message in err and err.count("\n") == 1


def test_missing_sequence_and_help(tmp_path, capsys):
    assert main(["pseudo-depth", str(tmp_path / "nothing"), "--teacher", "synthetic"]) == 2
    assert "no such file or folder" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["pseudo-depth", "--help"])
    assert exc.value.code == 0
    assert "--teacher" in capsys.readouterr().out
