"""Compact inference checkpoints: float16 / int8 weights, no optimiser, loadable everywhere a
checkpoint is; the int8 encoding's error bound; the shipped default model."""

from __future__ import annotations

import pytest
import torch

from depth.checkpoint import (
    CheckpointError,
    default_model_path,
    export_inference_checkpoint,
    load_checkpoint,
    save_checkpoint,
    save_inference_checkpoint,
)
from depth.config import ModelConfig
from scvo_base.config import config_to_dict
from depth.depth_net import DepthNet
from depth.pose_net import PoseNet

CFG = ModelConfig(width=64, height=64)


@pytest.fixture(scope="module")
def nets():
    torch.manual_seed(0)
    d, p = DepthNet(CFG), PoseNet(CFG)
    # non-trivial BatchNorm statistics, as a trained network has
    with torch.no_grad():
        for m in list(d.modules()) + list(p.modules()):
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
    return d.eval(), p.eval()


@pytest.fixture(scope="module")
def full_ckpt(nets, tmp_path_factory):
    path = tmp_path_factory.mktemp("full") / "last.ckpt"
    extra = {"iteration": 7, "optimizer": {"state": {}, "param_groups": []}}
    return save_checkpoint(path, *nets, training_config={"loss": {"mode": "v1"}}, metadata={"iteration": 7},
                           extra=extra)


@pytest.mark.parametrize("encoding", ["float16", "int8"])
def test_round_trip_weights_within_the_encodings_error(nets, tmp_path, encoding):
    path = save_inference_checkpoint(tmp_path / "m.ckpt", *nets, encoding=encoding, metadata={"note": "x"})
    ckpt = load_checkpoint(path)
    assert ckpt.extra is None and ckpt.metadata["weights_encoding"] == encoding and ckpt.metadata["note"] == "x"
    assert config_to_dict(ckpt.model_config) == config_to_dict(CFG)
    for own, loaded in ((nets[0], ckpt.depth_net), (nets[1], ckpt.pose_net)):
        a, b = own.state_dict(), loaded.state_dict()
        assert a.keys() == b.keys()
        for k in a:
            assert b[k].dtype == a[k].dtype, k  # decoded back to the network's own dtypes
            if not a[k].is_floating_point() or a[k].dim() < 2:
                assert torch.equal(a[k], b[k]), k  # biases, BatchNorm and counters are kept exactly
                continue
            w, w2 = a[k].float(), b[k].float()
            if encoding == "float16":
                assert torch.equal(w2, w.half().float()), k
            else:  # symmetric per-output-channel int8: error at most half a step of that channel
                step = w.abs().flatten(1).amax(1) / 127.0
                err = (w - w2).abs().flatten(1).amax(1)
                assert torch.all(err <= step * 0.5 + 1e-7), k


def test_int8_file_is_a_quarter_and_float16_half_of_float32(nets, tmp_path):
    full = save_checkpoint(tmp_path / "full.ckpt", *nets).stat().st_size
    half = save_inference_checkpoint(tmp_path / "h.ckpt", *nets, encoding="float16").stat().st_size
    quarter = save_inference_checkpoint(tmp_path / "q.ckpt", *nets, encoding="int8").stat().st_size
    assert 0.45 < half / full < 0.55
    assert 0.22 < quarter / full < 0.30


def test_int8_network_outputs_stay_close(nets, tmp_path):
    ckpt = load_checkpoint(save_inference_checkpoint(tmp_path / "q.ckpt", *nets, encoding="int8"))
    torch.manual_seed(1)
    x, y = torch.rand(2, 3, 64, 64), torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        d0, d1 = nets[0](x), ckpt.depth_net(x)
        p0, p1 = nets[1](x, y), ckpt.pose_net(x, y)
    assert ((d1 - d0).abs() / d0).max() < 0.05
    assert (p1 - p0).abs().max() < 0.05 * p0.abs().max() + 1e-6


def test_export_from_a_training_checkpoint_drops_the_resume_state(full_ckpt, tmp_path):
    out = export_inference_checkpoint(full_ckpt, tmp_path / "model.ckpt")
    ckpt = load_checkpoint(out, build=False)
    assert ckpt.extra is None
    assert ckpt.training_config == {"loss": {"mode": "v1"}} and ckpt.metadata["iteration"] == 7
    assert ckpt.metadata["source"] == str(full_ckpt)
    # build=False hands out float32 state dicts (what the trainer's init.checkpoint loads)
    assert all(v.dtype == torch.float32 for v in ckpt.depth_state_dict.values() if v.is_floating_point())
    assert out.stat().st_size < 0.6 * full_ckpt.stat().st_size


def test_bad_encodings_are_refused(nets, tmp_path):
    with pytest.raises(ValueError, match="encoding must be one of float16, int8"):
        save_inference_checkpoint(tmp_path / "x.ckpt", *nets, encoding="int4")
    path = save_inference_checkpoint(tmp_path / "m.ckpt", *nets, encoding="int8")
    data = torch.load(path, weights_only=True)
    data["compact"]["encoding"] = "int4"
    torch.save(data, tmp_path / "bad.ckpt")
    with pytest.raises(CheckpointError, match=r"bad\.ckpt: unknown compact weight encoding 'int4'"):
        load_checkpoint(tmp_path / "bad.ckpt")
    data["compact"]["encoding"] = "int8"
    key = next(k for k, v in data["compact"]["depth_net"].items() if isinstance(v, dict))
    data["compact"]["depth_net"][key]["q"] = data["compact"]["depth_net"][key]["q"].float()
    torch.save(data, tmp_path / "bad2.ckpt")
    with pytest.raises(CheckpointError, match=rf"bad2\.ckpt: depth_net\.{key}: bad int8 weight"):
        load_checkpoint(tmp_path / "bad2.ckpt")


def test_shipped_default_model_fits_the_budget_and_runs():
    path = default_model_path()
    assert path.stat().st_size <= 30 * 10**6  # the size budget
    ckpt = load_checkpoint(path)
    assert ckpt.extra is None and ckpt.metadata["weights_encoding"] in ("float16", "int8")
    mc = ckpt.model_config
    with torch.no_grad():
        depth = ckpt.depth_net(torch.rand(1, 3, mc.height, mc.width))
    assert depth.shape == (1, 1, mc.height, mc.width) and torch.isfinite(depth).all()


def test_shipped_default_model_sees_depth_in_a_real_frame(shared_data):
    """The warm start must carry depth structure, not a constant: the V1-only model shipped before
    predicted a log-depth spread of 0.003 on 7-Scenes with no correlation to the truth (-0.06)."""
    import numpy as np

    from depth.predictor import DepthPredictor
    from sequences.open import open_sequence

    seq = open_sequence(shared_data / "7scenes_redkitchen_0-499")
    predictor = DepthPredictor(default_model_path(), device="cpu")
    spreads, correlations = [], []
    for i in (400, 450, 499):  # frames the shipped model never trained on
        frame = seq[i]
        depth = predictor.predict_depth(frame.image, out_size=(frame.depth.shape[1], frame.depth.shape[0]))[0][0]
        valid = frame.depth > 0
        log_pred, log_gt = np.log(depth[valid]), np.log(frame.depth[valid])
        spreads.append(log_pred.std())
        correlations.append(np.corrcoef(log_pred, log_gt)[0, 1])
    assert min(spreads) > 0.03, spreads
    assert np.mean(correlations) > 0.25, correlations
