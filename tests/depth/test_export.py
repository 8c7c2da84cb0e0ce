"""Export: `scvo export CKPT OUT.onnx` writes DepthNet and PoseNet; onnxruntime matches PyTorch."""

import json

import numpy as np
import pytest
import torch

from depth import DepthNet, ModelConfig, PoseNet, save_checkpoint
from depth.export import ExportError, export_models, pose_path_for

CFG = ModelConfig(width=96, height=64, max_depth=80.0)
ort = pytest.importorskip("onnxruntime")
onnx = pytest.importorskip("onnx")


@pytest.fixture(scope="module")
def nets():
    torch.manual_seed(0)
    return DepthNet(CFG).eval(), PoseNet(CFG).eval()


@pytest.fixture(scope="module")
def exported(tmp_path_factory, nets):
    """One export through the CLI, shared by the tests below (exporting takes seconds)."""
    from scvo.cli import main

    root = tmp_path_factory.mktemp("export")
    ckpt = save_checkpoint(root / "ckpt.pt", *nets)
    out = root / "deploy" / "scvo.onnx"
    assert main(["export", str(ckpt), str(out)]) == 0
    return out


def _session(path):
    so = ort.SessionOptions()
    so.intra_op_num_threads = 2
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def test_files_and_naming(exported):
    assert exported.is_file()
    assert pose_path_for(exported) == exported.with_name("scvo.pose.onnx") and pose_path_for(exported).is_file()
    model = onnx.load(str(exported))
    assert model.opset_import[0].version >= 17
    props = {p.key: p.value for p in model.metadata_props}
    assert json.loads(props["scvo.model_config"])["max_depth"] == 80.0


def test_onnxruntime_depth_matches_pytorch_with_dynamic_batch(exported, nets):
    sess = _session(exported)
    assert [i.name for i in sess.get_inputs()] == ["image"] and [o.name for o in sess.get_outputs()] == ["depth"]
    for batch in (1, 3):
        x = torch.rand(batch, 3, 64, 96, generator=torch.Generator().manual_seed(batch))
        got = sess.run(None, {"image": x.numpy()})[0]
        with torch.no_grad():
            want = nets[0](x).numpy()
        assert got.shape == (batch, 1, 64, 96)
        np.testing.assert_allclose(got, want, atol=1e-4 * (CFG.max_depth - CFG.min_depth), rtol=0)


def test_onnxruntime_pose_matches_pytorch(exported, nets):
    sess = _session(pose_path_for(exported))
    gen = torch.Generator().manual_seed(9)
    tgt, ref = torch.rand(2, 3, 64, 96, generator=gen), torch.rand(2, 3, 64, 96, generator=gen)
    got = sess.run(None, {"img_tgt": tgt.numpy(), "img_ref": ref.numpy()})[0]
    with torch.no_grad():
        want = nets[1](tgt, ref).numpy()
    assert got.shape == (2, 6)
    np.testing.assert_allclose(got, want, atol=1e-6, rtol=1e-4)
    # the input order is part of the contract: swapped inputs give a different pose
    swapped = sess.run(None, {"img_tgt": ref.numpy(), "img_ref": tgt.numpy()})[0]
    assert np.abs(swapped - got).max() > 1e-6


@pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated:DeprecationWarning")
def test_torchscript_export(tmp_path, nets):
    result = export_models(nets, tmp_path / "m.pt", format="torchscript")
    assert result.pose_path == tmp_path / "m.pose.pt" and result.max_abs_diff["depth"] < 1e-5
    loaded = torch.jit.load(str(result.depth_path))
    x = torch.rand(2, 3, 64, 96)
    with torch.no_grad():
        torch.testing.assert_close(loaded(x), nets[0](x), atol=1e-5, rtol=1e-5)


def test_export_errors(tmp_path, nets, monkeypatch, capsys):
    with pytest.raises(ExportError, match="format must be one of"):
        export_models(nets, tmp_path / "m.onnx", format="tflite")
    with pytest.raises(ExportError, match="is a folder"):
        export_models(nets, tmp_path)
    import importlib

    orig = importlib.import_module

    def no_onnx(name, *a, **k):
        if name == "onnx":
            raise ModuleNotFoundError("No module named 'onnx'", name="onnx")
        return orig(name, *a, **k)

    monkeypatch.setattr(importlib, "import_module", no_onnx)
    with pytest.raises(ExportError, match=r"pip install 'scvo\[export\]'"):
        export_models(nets, tmp_path / "m.onnx", verify=False)
    monkeypatch.undo()
    # from the CLI: a missing checkpoint is one line and exit code 2
    from scvo.cli import main

    assert main(["export", str(tmp_path / "missing.pt"), str(tmp_path / "m.onnx")]) == 2
    assert "scvo: error:" in capsys.readouterr().err
