"""Checkpoints: round trip, weights_only safety, and a clear CheckpointError for every bad file."""

import os
import pickle

import pytest
import torch

from depth import CheckpointError, DepthNet, ModelConfig, PoseNet, load_checkpoint, save_checkpoint
from depth.checkpoint import FORMAT_VERSION

CFG = ModelConfig(width=96, height=64, min_depth=0.2, max_depth=50.0)


@pytest.fixture(scope="module")
def nets():
    torch.manual_seed(0)
    depth_net, pose_net = DepthNet(CFG), PoseNet(CFG)
    with torch.no_grad():  # non-default BN statistics, so buffers are really round-tripped
        depth_net.encoder.bn1.running_mean.uniform_(-1, 1)
        pose_net.encoder.layer2[0].bn1.running_var.uniform_(0.5, 2)
    return depth_net, pose_net


@pytest.fixture(scope="module")
def ckpt_path(tmp_path_factory, nets):
    path = tmp_path_factory.mktemp("ckpt") / "model.pt"
    opt = torch.optim.Adam(nets[0].decoder.parameters(), lr=1e-4)
    save_checkpoint(
        path, *nets, model_config=CFG,
        training_config={"lr": 1e-4, "loss": {"photo_weight": 1.0}, "frames": [0, 2]},
        metadata={"training_data": "7scenes_redkitchen_0-499", "iteration": 1234},
        extra={"optimizer": opt.state_dict(), "rng_torch": torch.get_rng_state(), "iteration": 1234},
    )
    return path


def test_round_trip_weights_and_configs(ckpt_path, nets):
    ckpt = load_checkpoint(ckpt_path)
    assert ckpt.model_config == CFG
    assert ckpt.training_config == {"lr": 1e-4, "loss": {"photo_weight": 1.0}, "frames": [0, 2]}
    assert ckpt.metadata["training_data"] == "7scenes_redkitchen_0-499" and ckpt.metadata["iteration"] == 1234
    assert "created" in ckpt.metadata and ckpt.metadata["torch_version"] == torch.__version__
    assert ckpt.format_version == FORMAT_VERSION and ckpt.scvo_version
    for mine, loaded in zip(nets, (ckpt.depth_net, ckpt.pose_net)):
        sd_a, sd_b = mine.state_dict(), loaded.state_dict()
        assert sd_a.keys() == sd_b.keys()
        for k in sd_a:
            torch.testing.assert_close(sd_a[k], sd_b[k], rtol=0, atol=0)
        assert not loaded.training  # eval mode
        assert loaded.cfg == CFG
    assert ckpt.extra["iteration"] == 1234
    assert ckpt.extra["rng_torch"].dtype == torch.uint8 and ckpt.extra["rng_torch"].shape == torch.get_rng_state().shape
    # the optimizer state dict goes back into an optimizer
    opt = torch.optim.Adam(ckpt.depth_net.decoder.parameters(), lr=1e-4)
    opt.load_state_dict(ckpt.extra["optimizer"])


def test_loaded_networks_compute_the_same_depth(ckpt_path, nets):
    ckpt = load_checkpoint(ckpt_path)
    x = torch.rand(1, 3, 64, 96)
    nets[0].eval()
    with torch.no_grad():
        torch.testing.assert_close(ckpt.depth_net(x), nets[0](x), rtol=0, atol=0)


def test_file_loads_with_plain_torch_weights_only(ckpt_path):
    data = torch.load(ckpt_path, weights_only=True)
    assert data["format"] == "scvo-checkpoint" and data["format_version"] == FORMAT_VERSION
    assert set(data) >= {"scvo_version", "model_config", "training_config", "metadata", "depth_net", "pose_net", "extra"}
    assert data["model_config"]["width"] == 96 and data["model_config"]["max_depth"] == 50.0


def test_build_false_keeps_state_dicts(ckpt_path):
    ckpt = load_checkpoint(ckpt_path, build=False)
    assert ckpt.depth_net is None and ckpt.pose_net is None
    assert "encoder.conv1.weight" in ckpt.depth_state_dict and "decoder.out.weight" in ckpt.pose_state_dict


def test_write_is_atomic_and_leaves_no_temporary_files(tmp_path, nets):
    path = tmp_path / "sub" / "ckpt.pt"
    save_checkpoint(path, *nets)
    save_checkpoint(path, *nets)  # overwrite in place
    assert sorted(p.name for p in path.parent.iterdir()) == ["ckpt.pt"]
    assert load_checkpoint(path).model_config == CFG


def test_non_plain_values_are_refused_by_name(tmp_path, nets):
    import numpy as np

    with pytest.raises(TypeError, match=r"extra\.rng\.numpy: ndarray"):
        save_checkpoint(tmp_path / "x.pt", *nets, extra={"rng": {"numpy": np.zeros(3)}})
    with pytest.raises(TypeError, match=r"metadata\.path: PosixPath"):
        save_checkpoint(tmp_path / "x.pt", *nets, metadata={"path": tmp_path})
    # subclasses of plain types pickle as their own class, which weights_only refuses
    with pytest.raises(TypeError, match=r"metadata\.loss: float64"):
        save_checkpoint(tmp_path / "x.pt", *nets, metadata={"loss": np.float64(0.5)})
    with pytest.raises(TypeError, match=r"training_config\.torch: TorchVersion"):
        save_checkpoint(tmp_path / "x.pt", *nets, training_config={"torch": torch.__version__})
    assert not (tmp_path / "x.pt").exists()


def test_mismatched_pose_net_config_is_refused(tmp_path, nets):
    with pytest.raises(ValueError, match="pose_net.cfg differs"):
        save_checkpoint(tmp_path / "x.pt", nets[0], PoseNet(ModelConfig(width=96, height=64)))


def test_wrapped_networks_are_saved_unwrapped(tmp_path, nets):
    path = tmp_path / "wrapped.pt"
    save_checkpoint(path, torch.nn.DataParallel(nets[0]), nets[1])
    assert "encoder.conv1.weight" in torch.load(path, weights_only=True)["depth_net"]
    load_checkpoint(path)
    with pytest.raises(TypeError, match="expected a DepthNet and a PoseNet"):
        save_checkpoint(path, nets[1], nets[0])


def test_cuda_map_location_without_cuda(tmp_path, ckpt_path):
    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    with pytest.raises(CheckpointError, match="CUDA is not available"):
        load_checkpoint(ckpt_path, map_location="cuda")


def test_missing_file(tmp_path):
    with pytest.raises(CheckpointError, match="checkpoint file not found"):
        load_checkpoint(tmp_path / "nope.pt")


def test_truncated_file(tmp_path, ckpt_path):
    data = ckpt_path.read_bytes()
    bad = tmp_path / "half.pt"
    bad.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"half\.pt: truncated or not a scvo checkpoint"):
        load_checkpoint(bad)
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    with pytest.raises(CheckpointError, match="truncated or not a scvo checkpoint"):
        load_checkpoint(empty)


def test_arbitrary_pickle_is_refused(tmp_path):
    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    path = tmp_path / "evil.pt"
    with open(path, "wb") as f:
        pickle.dump({"format": "scvo-checkpoint", "x": Evil()}, f, protocol=2)
    with pytest.raises(CheckpointError, match="evil.pt"):
        load_checkpoint(path)


def test_foreign_torch_file_is_refused(tmp_path):
    path = tmp_path / "plain.pt"
    torch.save({"weights": torch.zeros(3)}, path)
    with pytest.raises(CheckpointError, match="not a scvo checkpoint"):
        load_checkpoint(path)


def _rewrite(src, dst, **changes):
    data = torch.load(src, weights_only=True)
    for k, v in changes.items():
        if v is None:
            del data[k]
        else:
            data[k] = v
    torch.save(data, dst)
    return dst


def test_newer_format_version_is_refused(tmp_path, ckpt_path):
    path = _rewrite(ckpt_path, tmp_path / "future.pt", format_version=FORMAT_VERSION + 1, scvo_version="9.0.0")
    with pytest.raises(CheckpointError, match=rf"format version {FORMAT_VERSION + 1} \(written by scvo 9\.0\.0\) is newer"):
        load_checkpoint(path)


def test_missing_entries_are_listed(tmp_path, ckpt_path):
    path = _rewrite(ckpt_path, tmp_path / "nopose.pt", pose_net=None)
    with pytest.raises(CheckpointError, match="missing entries: pose_net"):
        load_checkpoint(path)


def test_missing_unexpected_and_mismatched_weights_are_listed(tmp_path, ckpt_path):
    data = torch.load(ckpt_path, weights_only=True)
    sd = dict(data["depth_net"])
    del sd["decoder.dispconv.0.weight"]
    sd["decoder.extra.weight"] = torch.zeros(1)
    sd["encoder.conv1.weight"] = torch.zeros(64, 3, 5, 5)
    path = _rewrite(ckpt_path, tmp_path / "keys.pt", depth_net=sd)
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(path)
    msg = str(err.value)
    assert "depth_net missing keys: decoder.dispconv.0.weight" in msg
    assert "depth_net unexpected keys: decoder.extra.weight" in msg
    assert "depth_net shape mismatch: encoder.conv1.weight (file (64, 3, 5, 5), model (64, 3, 7, 7))" in msg


def test_config_that_does_not_parse_is_a_checkpoint_error(tmp_path, ckpt_path):
    data = torch.load(ckpt_path, weights_only=True)
    path = _rewrite(ckpt_path, tmp_path / "cfg.pt", model_config={**data["model_config"], "encoder_kind": "vit"})
    with pytest.raises(CheckpointError, match="unknown key.*encoder_kind"):
        load_checkpoint(path)


def test_loaded_nets_use_the_stored_depth_range(tmp_path, nets):
    path = tmp_path / "ckpt.pt"
    save_checkpoint(path, *nets)
    ckpt = load_checkpoint(path)
    assert ckpt.depth_net.cfg.min_depth == 0.2 and ckpt.depth_net.disp_b == pytest.approx(1 / 50.0)
