"""DepthPredictor: resizing with matching intrinsics, batching, poses, descriptors, bad input."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from depth import DepthNet, DepthPredictor, ModelConfig, PoseNet, pose_vec_to_mat, save_checkpoint
from depth.geometry import pixel_grid, scale_intrinsics

CFG = ModelConfig(width=96, height=64)
# intrinsics of 150x100 input frames, asymmetric on purpose (fx != fy, off-centre principal point)
K_IN = np.array([[120.0, 0.0, 70.3], [0.0, 95.0, 44.6], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def nets():
    torch.manual_seed(0)
    return DepthNet(CFG).eval(), PoseNet(CFG).eval()


@pytest.fixture(scope="module")
def predictor(nets):
    return DepthPredictor(nets, device="cpu")


def _frames(n=3, h=100, w=150, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (n, h, w, 3), dtype=np.uint8)


def test_depth_comes_back_at_input_size_with_the_same_K(predictor):
    frames = _frames(2)
    depth, K = predictor.predict_depth(frames, K_IN)
    assert depth.shape == (2, 100, 150) and depth.dtype == np.float32
    assert depth.min() >= 0.1 and depth.max() <= 100.0
    np.testing.assert_allclose(K, K_IN)
    one, K_none = predictor.predict_depth(frames[0])
    assert one.shape == (1, 100, 150) and K_none is None


def test_out_size_and_K_follow_scale_intrinsics(predictor):
    depth, K = predictor.predict_depth(_frames(1), K_IN, out_size=(48, 40))
    assert depth.shape == (1, 40, 48)
    np.testing.assert_allclose(K, scale_intrinsics(K_IN, 48 / 150, 40 / 100))
    depth_m, K_m = predictor.predict_depth(_frames(1), K_IN, out_size="model")
    assert depth_m.shape == (1, 64, 96)
    np.testing.assert_allclose(K_m, predictor.model_K(K_IN, (150, 100)))
    Ks = np.stack([K_IN, 2 * K_IN])
    Ks[1, 2, 2] = 1
    _, K_batch = predictor.predict_depth(_frames(2), Ks, out_size=(48, 40))
    assert K_batch.shape == (2, 3, 3)
    np.testing.assert_allclose(K_batch[1], scale_intrinsics(Ks[1], 48 / 150, 40 / 100))


@pytest.mark.parametrize("out_size", [(230, 170), (60, 52)])  # up- and downsampling, new aspect
def test_a_plane_predicted_at_model_resolution_stays_the_same_plane_at_out_size(nets, out_size):
    """Stand in a network that sees a known plane (n . X = 1 in the camera frame) with the model's
    K: depth returned at out_size, back-projected with the returned K, must lie on that plane."""
    predictor = DepthPredictor(nets, device="cpu")
    n = torch.tensor([0.2, -0.15, 0.5], dtype=torch.float64)  # tilted: depth 1.4 .. 3.4 across the image
    K_model = torch.from_numpy(predictor.model_K(K_IN, (150, 100)))
    w_m, h_m = predictor.size
    rays = torch.linalg.inv(K_model) @ pixel_grid(h_m, w_m, dtype=torch.float64)
    plane_depth = (1.0 / (n @ rays)).reshape(1, 1, h_m, w_m).float()

    def fake_infer(x, want_features):
        assert x.shape[-2:] == (h_m, w_m)  # the input was resized to the model's resolution
        return plane_depth.expand(x.shape[0], 1, h_m, w_m), None

    predictor._infer_depth = fake_infer
    depth, K_out = predictor.predict_depth(_frames(1), K_IN, out_size=out_size)
    w_o, h_o = out_size
    X = torch.linalg.inv(torch.from_numpy(K_out)) @ pixel_grid(h_o, w_o, dtype=torch.float64)
    X = X * torch.from_numpy(depth[0].astype(np.float64)).reshape(1, -1)
    residual = (n @ X - 1.0).reshape(h_o, w_o)
    # pixels whose source position lies inside the model grid (the border clamps, as any resize does)
    u_src = (torch.arange(w_o) + 0.5) * w_m / w_o - 0.5
    v_src = (torch.arange(h_o) + 0.5) * h_m / h_o - 0.5
    inside = ((v_src >= 0) & (v_src <= h_m - 1))[:, None] & ((u_src >= 0) & (u_src <= w_m - 1))[None, :]
    assert inside.float().mean() > 0.9
    assert residual[inside].abs().max() < 2e-6, residual[inside].abs().max()
    # a K that ignores the half-pixel rule (plain scaling of cx, cy) is measurably off the plane
    K_naive = K_IN * np.array([[w_o / 150], [h_o / 100], [1.0]])
    Xn = torch.linalg.inv(torch.from_numpy(K_naive)) @ pixel_grid(h_o, w_o, dtype=torch.float64)
    Xn = Xn * torch.from_numpy(depth[0].astype(np.float64)).reshape(1, -1)
    naive = (n @ Xn - 1.0).reshape(h_o, w_o)[inside].abs().max()
    assert naive > 2e-5, naive  # a fraction of a pixel of principal-point error


def test_uint8_float_list_and_batching_agree(nets, predictor):
    frames = _frames(3)
    d_u8, _ = predictor.predict_depth(frames)
    d_float, _ = predictor.predict_depth(frames.astype(np.float32) / 255)
    d_list, _ = predictor.predict_depth(list(frames))
    d_tensor, _ = predictor.predict_depth(torch.from_numpy(frames).permute(0, 3, 1, 2))
    one_by_one = DepthPredictor(nets, device="cpu", batch_size=1)
    d_single, _ = one_by_one.predict_depth(frames)
    for other in (d_float, d_list, d_tensor, d_single):
        np.testing.assert_allclose(other, d_u8, rtol=1e-5, atol=1e-5)


def test_optimised_path_equals_eager(nets):
    frames = _frames(2)
    fast = DepthPredictor(nets, device="cpu", optimize=True)
    plain = DepthPredictor(nets, device="cpu", optimize=False)
    np.testing.assert_allclose(fast.predict_depth(frames)[0], plain.predict_depth(frames)[0], atol=1e-4, rtol=0)
    np.testing.assert_allclose(fast.predict_poses(frames, frames[::-1]), plain.predict_poses(frames, frames[::-1]), atol=1e-6)


def test_onnxruntime_backend_equals_torch(nets):
    pytest.importorskip("onnxruntime")
    frames = _frames(2)
    plain = DepthPredictor(nets, device="cpu", optimize=False)
    ort = DepthPredictor(nets, device="cpu", backend="onnxruntime")
    a, b = plain.predict(frames, K_IN, descriptor=True), ort.predict(frames, K_IN, descriptor=True)
    np.testing.assert_allclose(b.depth, a.depth, atol=1e-4, rtol=0)
    np.testing.assert_allclose(b.K, a.K)
    np.testing.assert_allclose(b.descriptor, a.descriptor, atol=1e-5)
    np.testing.assert_allclose(ort.descriptor(frames), a.descriptor, atol=1e-5)
    np.testing.assert_allclose(ort.predict_poses(frames, frames[::-1]), plain.predict_poses(frames, frames[::-1]), atol=1e-6)
    with pytest.raises(ValueError, match="backend='onnxruntime' runs on device='cpu' in precision='float32'"):
        DepthPredictor(nets, device="cpu", backend="onnxruntime", precision="bfloat16")
    with pytest.raises(ValueError, match="backend must be one of"):
        DepthPredictor(nets, backend="tensorrt")


def test_bfloat16_precision_is_close(nets):
    frames = _frames(1)
    fp32, _ = DepthPredictor(nets, device="cpu").predict_depth(frames)
    bf16, _ = DepthPredictor(nets, device="cpu", precision="bfloat16").predict_depth(frames)
    assert np.abs(bf16 - fp32).max() / fp32.mean() < 0.05


def test_pose_is_T_ref_tgt_of_the_resized_frames(nets, predictor):
    frames = _frames(2)
    T = predictor.predict_pose(frames[0], frames[1])
    assert T.shape == (4, 4) and T.dtype == np.float64
    x = torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255
    x = F.interpolate(x, size=(64, 96), mode="bilinear", align_corners=False, antialias=True).clamp(0, 1)
    with torch.no_grad():
        expected = pose_vec_to_mat(nets[1](x[:1], x[1:]).double())[0].numpy()
    np.testing.assert_allclose(T, expected, atol=1e-6)
    Ts = predictor.predict_poses(frames, frames[::-1])
    assert Ts.shape == (2, 4, 4)
    np.testing.assert_allclose(Ts[0], T, atol=1e-9)
    np.testing.assert_allclose(Ts[:, 3], np.tile([0, 0, 0, 1.0], (2, 1)))
    # a reversed view of one frame (negative strides) is accepted
    np.testing.assert_allclose(predictor.predict_poses(frames[:1][::-1], frames[1:2]), Ts[:1], atol=1e-9)


def test_descriptor_is_unit_norm_and_shared_with_predict(predictor):
    frames = _frames(3)
    desc = predictor.descriptor(frames)
    assert desc.shape == (3, 512) and desc.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(desc, axis=1), 1.0, rtol=1e-5)
    both = predictor.predict(frames, descriptor=True)
    np.testing.assert_allclose(both.descriptor, desc, atol=1e-6)
    np.testing.assert_allclose(predictor.descriptor(frames[1]), desc[1:2], atol=1e-6)


def test_loads_from_a_checkpoint_path_and_sets_threads(tmp_path, nets):
    path = save_checkpoint(tmp_path / "c.pt", *nets)
    before = torch.get_num_threads()
    try:
        p = DepthPredictor(path, device="auto", threads=1)
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
    assert p.device.type in ("cpu", "cuda") and p.size == (96, 64)
    assert p.predict_depth(_frames(1))[0].shape == (1, 100, 150)


@pytest.mark.parametrize("optimize", [True, False])
def test_callers_networks_are_left_alone(optimize):
    depth_net, pose_net = DepthNet(CFG).train(), PoseNet(CFG).train()
    DepthPredictor((depth_net, pose_net), device="cpu", optimize=optimize).predict_depth(_frames(1))
    assert depth_net.training and pose_net.training
    assert sum(isinstance(m, torch.nn.BatchNorm2d) for m in depth_net.modules()) == 20


def test_depth_only_predictor_has_no_pose(nets):
    p = DepthPredictor(nets[0], device="cpu")
    with pytest.raises(ValueError, match="no PoseNet"):
        p.predict_pose(_frames(1)[0], _frames(1)[0])


@pytest.mark.parametrize(
    "images, K, out_size, match",
    [
        (np.zeros((100, 150, 4), np.uint8), None, None, r"images must be \(H, W, 3\)"),
        (np.zeros((100, 150), np.uint8), None, None, r"images must be \(H, W, 3\)"),
        (np.zeros((0, 150, 3), np.uint8), None, None, "images is empty"),
        (np.zeros((1, 100, 0, 3), np.uint8), None, None, "images is empty"),
        (np.full((100, 150, 3), np.nan, np.float32), None, None, "images contains NaN or Inf"),
        (np.full((100, 150, 3), np.inf, np.float32), None, None, "images contains NaN or Inf"),
        (np.full((100, 150, 3), 200.0, np.float32), None, None, r"images float values must lie in \[0, 1\]"),
        (np.zeros((100, 150, 3), np.int16), None, None, "uint8 or float"),
        ([np.zeros((100, 150, 3), np.uint8), np.zeros((90, 150, 3), np.uint8)], None, None, "share a shape"),
        ([], None, None, "images is an empty list"),
        (np.zeros((100, 150, 3), np.uint8), np.eye(4), None, r"K must be \(3, 3\) or \(1, 3, 3\)"),
        (np.zeros((100, 150, 3), np.uint8), np.eye(3)[:2], None, r"K must be \(3, 3\)"),
        (np.zeros((100, 150, 3), np.uint8), np.full((3, 3), np.nan), None, "K contains NaN"),
        (np.zeros((100, 150, 3), np.uint8), None, (0, 10), "out_size must be positive"),
        (np.zeros((100, 150, 3), np.uint8), None, "big", r"out_size must be \(width, height\)"),
    ],
)
def test_bad_input_names_the_argument(predictor, images, K, out_size, match):
    with pytest.raises(ValueError, match=match):
        predictor.predict_depth(images, K, out_size)


def test_bad_pose_and_constructor_arguments(nets, predictor):
    a = _frames(1)[0]
    with pytest.raises(ValueError, match="img_ref contains NaN"):
        predictor.predict_pose(a, np.full(a.shape, np.nan, np.float32))
    with pytest.raises(ValueError, match="img_tgt and img_ref must have the same shape"):
        predictor.predict_pose(a, a[:50])
    with pytest.raises(ValueError, match="img_tgt must be one"):
        predictor.predict_pose(_frames(2), _frames(2))
    with pytest.raises(ValueError, match="precision"):
        DepthPredictor(nets, precision="int8")
    with pytest.raises(ValueError, match="threads"):
        DepthPredictor(nets, threads=0)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA is not available"):
            DepthPredictor(nets, device="cuda")
