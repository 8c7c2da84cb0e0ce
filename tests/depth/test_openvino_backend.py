"""DepthPredictor(backend="openvino"): float32 equal to torch; int8 (encoders quantised by NNCF on
calibration frames) within 1 % of float32 depth on held-out real frames; clear errors."""

import numpy as np
import pytest
import torch

from depth import ModelConfig
from depth.checkpoint import default_model_path
from depth.depth_net import DepthNet
from depth.pose_net import PoseNet
from depth.predictor import DepthPredictor

pytest.importorskip("openvino")
pytest.importorskip("nncf")

CFG = ModelConfig(width=96, height=64, num_scales=1)


@pytest.fixture(scope="module")
def nets():
    torch.manual_seed(0)
    return DepthNet(CFG).eval(), PoseNet(CFG).eval()


@pytest.fixture(scope="module")
def frames():
    # asymmetric content (a ramp plus noise) at a size that is not the model's: the resize runs too
    rng = np.random.default_rng(0)
    ramp = np.linspace(0, 200, 120, dtype=np.float32)[None, :, None]
    return np.clip(ramp + rng.normal(0, 30, (6, 80, 120, 3)), 0, 255).astype(np.uint8)


def test_float32_equals_torch(nets, frames):
    torch_pred = DepthPredictor(nets, device="cpu", threads=2)
    ov_pred = DepthPredictor(nets, device="cpu", threads=2, backend="openvino")
    a, b = torch_pred.predict(frames, descriptor=True), ov_pred.predict(frames, descriptor=True)
    assert b.depth.shape == a.depth.shape == (6, 80, 120)
    np.testing.assert_allclose(b.depth, a.depth, rtol=1e-4)
    np.testing.assert_allclose(b.descriptor, a.descriptor, atol=1e-5)
    np.testing.assert_allclose(ov_pred.predict_poses(frames[1:], frames[:-1]),
                               torch_pred.predict_poses(frames[1:], frames[:-1]), atol=1e-5)
    np.testing.assert_allclose(ov_pred.descriptor(frames), a.descriptor, atol=1e-5)


def test_int8_shipped_model_depth_within_one_percent_on_held_out_frames(shared_data):
    """Calibrated on frames 0-199 of the 7-Scenes excerpt, compared on 400-499 (measured: depth
    0.07 % from float32 on average; with the whole decoder quantised too it moved by 50-67 %)."""
    from sequences.open import open_sequence

    seq = open_sequence(shared_data / "7scenes_redkitchen_0-499", load_depth=False)
    calibration = np.stack([seq[i].image for i in range(0, 200, 10)])
    test = np.stack([seq[i].image for i in range(400, 500, 12)])
    fp32 = DepthPredictor(default_model_path(), device="cpu", threads=2, backend="openvino")
    int8 = DepthPredictor(default_model_path(), device="cpu", threads=2, backend="openvino", precision="int8",
                          calibration=calibration)
    d32, d8 = fp32.predict_depth(test)[0], int8.predict_depth(test)[0]
    rel = np.abs(d8 - d32) / d32
    assert rel.mean(axis=(1, 2)).max() < 0.01, rel.mean(axis=(1, 2))
    assert np.corrcoef(np.log(d8).ravel(), np.log(d32).ravel())[0, 1] > 0.99
    # PoseNet: the same motion, to a few per cent of the step (measured 1.8 % and 0.05 deg on average;
    # with its first convolution and last stage in int8 too: 11 % and 0.29 deg, 0.9 deg at most)
    p32, p8 = fp32.predict_poses(test[1:], test[:-1]), int8.predict_poses(test[1:], test[:-1])
    t32, t8 = p32[:, :3, 3], p8[:, :3, 3]
    assert np.linalg.norm(t8 - t32, axis=1).mean() < 0.06 * np.linalg.norm(t32, axis=1).mean()
    cos = np.einsum("nij,nij->n", p8[:, :3, :3], p32[:, :3, :3])  # trace(R8^T R32)
    assert np.degrees(np.arccos(np.clip((cos - 1) / 2, -1, 1))).max() < 0.5


def test_int8_needs_calibration_and_the_openvino_backend(nets, frames):
    with pytest.raises(ValueError, match="calibration frames"):
        DepthPredictor(nets, device="cpu", backend="openvino", precision="int8")
    with pytest.raises(ValueError, match="at least 2 calibration frames"):
        DepthPredictor(nets, device="cpu", backend="openvino", precision="int8", calibration=frames[:1])
    with pytest.raises(ValueError, match="needs backend='openvino'"):
        DepthPredictor(nets, device="cpu", precision="int8", calibration=frames)
    with pytest.raises(ValueError, match="for precision='int8' only"):
        DepthPredictor(nets, device="cpu", backend="openvino", calibration=frames)
    with pytest.raises(ValueError, match="runs on device='cpu'"):
        DepthPredictor(nets, device="cpu", backend="openvino", precision="bfloat16")


def test_int8_runs_with_a_depth_net_alone(nets, frames):
    pred = DepthPredictor(nets[0], device="cpu", backend="openvino", precision="int8", calibration=frames)
    assert pred.predict_depth(frames[:2])[0].shape == (2, 80, 120)
    with pytest.raises(ValueError, match="no PoseNet"):
        pred.predict_pose(frames[0], frames[1])
