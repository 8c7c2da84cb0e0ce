"""`scvo depth CKPT SEQ OUT/` on the real 7-Scenes excerpt, through the CLI entry point."""

import cv2
import numpy as np
import pytest
import torch
import yaml

from depth import DepthNet, DepthPredictor, ModelConfig, PoseNet, save_checkpoint
from depth.depth_io import read_png16_depth
from scvo.cli import main

SCENE = "7scenes_redkitchen_0-499"


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    torch.manual_seed(0)
    cfg = ModelConfig(width=96, height=64)
    return save_checkpoint(tmp_path_factory.mktemp("ckpt") / "c.pt", DepthNet(cfg), PoseNet(cfg))


def test_writes_a_depth_folder_for_a_slice_of_a_real_sequence(tmp_path, ckpt, shared_data):
    from sequences import open_sequence

    seq_path = shared_data / SCENE
    out = tmp_path / "out"
    argv = ["depth", str(ckpt), str(seq_path), str(out), "--frames", "0:12:3", "--size", "320x240",
            "--batch-size", "3", "--no-progress"]
    assert main(argv) == 0
    seq = open_sequence(seq_path, size=(320, 240), load_depth=False, end=12, stride=3)
    ids = [seq.frame_id(i) for i in range(len(seq))]
    assert len(ids) == 4
    assert sorted(p.stem for p in (out / "depth").iterdir()) == sorted(ids)
    assert sorted(p.stem for p in (out / "preview").iterdir()) == sorted(ids)
    info = yaml.safe_load((out / "depth_info.yaml").read_text())
    assert info["map_size"] == [320, 240] and info["sequence"]["name"] == SCENE
    np.testing.assert_allclose(info["K"], seq.K, atol=1e-6)
    # the PNGs hold what the predictor computes for those frames
    predictor = DepthPredictor(ckpt, device="cpu")
    expected, _ = predictor.predict_depth([seq[i].image for i in range(len(seq))])
    for i, fid in enumerate(ids):
        got = read_png16_depth(out / "depth" / f"{fid}.png", info["png_scale"])
        np.testing.assert_allclose(got, expected[i], atol=1.01 / info["png_scale"])
    # a second run finds everything done
    mtime = (out / "depth" / f"{ids[0]}.png").stat().st_mtime_ns
    assert main(argv) == 0
    assert (out / "depth" / f"{ids[0]}.png").stat().st_mtime_ns == mtime


def test_int8_openvino_depth_is_close_to_float32(tmp_path, ckpt, shared_data):
    pytest.importorskip("openvino")
    pytest.importorskip("nncf")
    seq_path = shared_data / SCENE
    base = ["depth", str(ckpt), str(seq_path), None, "--frames", "0:40:8", "--size", "160x120", "--no-progress"]
    for name, extra in (("fp32", []), ("int8", ["--backend", "openvino", "--precision", "int8"])):
        argv = [str(tmp_path / name) if a is None else a for a in base] + extra
        assert main(argv) == 0
    info = yaml.safe_load((tmp_path / "int8" / "depth_info.yaml").read_text())
    assert (info["backend"], info["precision"]) == ("openvino", "int8")
    for png in (tmp_path / "fp32" / "depth").iterdir():
        a = read_png16_depth(png, info["png_scale"])
        b = read_png16_depth(tmp_path / "int8" / "depth" / png.name, info["png_scale"])
        assert np.mean(np.abs(b - a) / a) < 0.02


def test_user_errors_are_one_line(tmp_path, ckpt, shared_data, capsys):
    seq_path = str(shared_data / SCENE)
    cases = [
        ["depth", str(tmp_path / "missing.pt"), seq_path, str(tmp_path / "o")],
        ["depth", str(ckpt), str(tmp_path / "no_such_sequence"), str(tmp_path / "o")],
        ["depth", str(ckpt), seq_path, str(tmp_path / "o"), "--frames", "a:b"],
        ["depth", str(ckpt), seq_path, str(tmp_path / "o"), "--out-size", "big"],
    ]
    for argv in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("scvo: error:"), err
