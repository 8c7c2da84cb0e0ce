"""PoseNet: output layout and scaling, and the direction of the transform it stands for.

The direction is pinned by *learning* it the way training does: the output goes through
``inverse_warp(img_ref, depth_tgt, pose_vec_to_mat(PoseNet(tgt, ref)), K)`` and the photometric
error is minimised on rendered pairs with known motion; what it converges to must be T_ref_tgt
(and T_tgt_ref with the inputs swapped), and chaining as the docstring says must give the
ground-truth trajectory.
"""

import pytest
import torch

from depth import ModelConfig, PoseNet, pose_vec_to_mat
from depth import geometry as g

H, W = 64, 96
# asymmetric intrinsics: fx != fy, principal point off-centre
K = torch.tensor([[80.0, 0.0, 45.3], [0.0, 70.0, 30.1], [0.0, 0.0, 1.0]], dtype=torch.float64)


def _pose(t, r) -> torch.Tensor:
    return g.pose_vec_to_mat(torch.tensor([list(t) + list(r)], dtype=torch.float64))[0]


def _render(T_world_cam: torch.Tensor):
    """Ray-cast the slanted plane z_w = 4 + 0.3 x_w with a multi-frequency texture: (image, depth)."""
    rays = torch.linalg.inv(K) @ g.pixel_grid(H, W, dtype=torch.float64)  # z = 1, so t_hit = depth
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3:]
    d = R @ rays
    s = (4 - t[2] + 0.3 * t[0]) / (d[2] - 0.3 * d[0])
    x, y = (t + s * d)[:2]
    tex = torch.stack([
        0.5 + 0.25 * torch.sin(7 * x + 1) + 0.25 * torch.cos(5 * y),
        0.5 + 0.25 * torch.sin(4 * x - 3 * y) + 0.2 * torch.cos(11 * y + 2),
        0.5 + 0.3 * torch.sin(6 * x + 9 * y) * torch.cos(3 * x),
    ])
    return tex.reshape(1, 3, H, W).clamp(0, 1).float(), s.reshape(1, 1, H, W).float()


def _photometric(img_tgt, img_ref, depth_tgt, T_ref_tgt):
    warped, valid = g.inverse_warp(img_ref, depth_tgt, T_ref_tgt, K.float())
    return ((warped - img_tgt).abs().mean(1, keepdim=True) * valid).sum() / valid.sum()


@pytest.fixture(scope="module")
def net():
    torch.manual_seed(0)
    return PoseNet(ModelConfig(width=W, height=H)).eval()


def test_output_shape_and_near_identity_at_init(net):
    x = torch.rand(3, 3, H, W)
    with torch.no_grad():
        vec = net(x, torch.rand(3, 3, H, W))
    assert vec.shape == (3, 6) and vec.dtype == torch.float32
    assert vec.abs().max() < 5e-3  # x0.01 scaling: translations of mm, rotations of a fraction of a degree
    T = net.pose_matrix(x, x)
    assert T.shape == (3, 4, 4)
    torch.testing.assert_close(T, torch.eye(4).expand(3, 4, 4), atol=1e-2, rtol=0)


def test_pose_scale_multiplies_the_raw_output(net):
    x, y = torch.rand(2, 3, H, W), torch.rand(2, 3, H, W)
    other = PoseNet(ModelConfig(width=W, height=H, pose_scale=0.05)).eval()
    other.load_state_dict(net.state_dict())
    with torch.no_grad():
        torch.testing.assert_close(other(x, y), 5 * net(x, y), rtol=1e-5, atol=1e-8)


def test_pose_matrix_is_translation_then_axis_angle(net):
    # pose_matrix = pose_vec_to_mat(forward): first three entries translation, last three a rotation vector
    x, y = torch.rand(1, 3, H, W), torch.rand(1, 3, H, W)
    with torch.no_grad():
        vec, T = net(x, y), net.pose_matrix(x, y)
    torch.testing.assert_close(T[0, :3, 3], vec[0, :3])
    angle = vec[0, 3:].norm()
    axis = vec[0, 3:] / angle
    torch.testing.assert_close((T[0, :3, :3] @ axis), axis, atol=1e-6, rtol=0)  # the axis is fixed
    torch.testing.assert_close(torch.acos((torch.trace(T[0, :3, :3]) - 1) / 2), angle, atol=1e-3, rtol=0)


def test_uint8_and_float_inputs_agree(net):
    a = (torch.rand(1, 3, H, W) * 255).round().to(torch.uint8)
    b = (torch.rand(1, 3, H, W) * 255).round().to(torch.uint8)
    with torch.no_grad():
        torch.testing.assert_close(net(a, b), net(a.float() / 255, b.float() / 255), rtol=1e-5, atol=1e-8)


def test_photometric_training_learns_T_ref_tgt_and_its_inverse_for_swapped_inputs():
    """Train through the warp on (A, B) and (B, A); the output must converge to T_B_A and T_A_B.

    The encoder is frozen (eval mode, features computed once) so this runs in seconds; the decoder
    still has to tell the input order apart from the encoder's features of the stacked pair.
    """
    torch.manual_seed(0)
    net = PoseNet(ModelConfig(width=W, height=H)).eval()
    T_world_a = torch.eye(4, dtype=torch.float64)
    T_world_b = _pose((0.12, -0.06, 0.1), (0.02, -0.03, 0.015))
    img_a, depth_a = _render(T_world_a)
    img_b, depth_b = _render(T_world_b)
    tgt, ref, depth_tgt = torch.cat([img_a, img_b]), torch.cat([img_b, img_a]), torch.cat([depth_a, depth_b])
    T_b_a = torch.linalg.inv(T_world_b) @ T_world_a
    truth = torch.stack([T_b_a, torch.linalg.inv(T_b_a)]).float()  # T_ref_tgt of each pair

    with torch.no_grad():
        feats = net.encoder(net.normalize(torch.cat([tgt, ref], 1)))[-1]
    opt = torch.optim.Adam(net.decoder.parameters(), lr=1e-3)
    for _ in range(200):
        loss = _photometric(tgt, ref, depth_tgt, pose_vec_to_mat(net.pose_scale * net.decoder(feats)))
        opt.zero_grad()
        loss.backward()
        opt.step()

    with torch.no_grad():
        T_pred = net.pose_matrix(tgt, ref)  # the real forward, inputs as documented: (tgt, ref)
    t_err = (T_pred[:, :3, 3] - truth[:, :3, 3]).norm(dim=1)
    t_err_inverse = (T_pred[:, :3, 3] - torch.linalg.inv(truth)[:, :3, 3]).norm(dim=1)
    t_norm = truth[:, :3, 3].norm(dim=1)
    assert (t_err < 0.4 * t_norm).all(), (T_pred, truth)
    assert (t_err < 0.25 * t_err_inverse).all()
    rot_err = g.matrix_to_axis_angle(T_pred[:, :3, :3] @ truth[:, :3, :3].transpose(1, 2)).norm(dim=1)
    assert (rot_err < 0.5 * g.matrix_to_axis_angle(truth[:, :3, :3]).norm(dim=1)).all()
    assert _photometric(tgt, ref, depth_tgt, T_pred) < 0.5 * _photometric(tgt, ref, depth_tgt, torch.linalg.inv(T_pred))


def test_chaining_rule_of_the_docstring_recovers_a_known_trajectory():
    """Fit each consecutive pair's pose vector through the training warp (tgt = cur, ref = prev)
    and chain T_world_cur = T_world_prev @ pose_vec_to_mat(vec): the ground truth comes back."""
    gt = [
        torch.eye(4, dtype=torch.float64),
        _pose((0.10, -0.04, 0.08), (0.015, -0.02, 0.01)),
    ]
    gt.append(gt[1] @ _pose((-0.06, 0.05, 0.1), (-0.01, 0.025, -0.02)))
    frames = [_render(T) for T in gt]
    T_world_cur = gt[0].clone()
    for (img_prev, _), (img_cur, depth_cur), T_true in zip(frames, frames[1:], gt[1:]):
        vec = torch.zeros(1, 6, requires_grad=True)
        opt = torch.optim.Adam([vec], lr=5e-3)
        for _ in range(150):
            loss = _photometric(img_cur, img_prev, depth_cur, pose_vec_to_mat(vec))
            opt.zero_grad()
            loss.backward()
            opt.step()
        T_prev_cur = pose_vec_to_mat(vec.detach().double())[0]
        T_world_cur = T_world_cur @ T_prev_cur
        assert (T_world_cur[:3, 3] - T_true[:3, 3]).norm() < 0.02
        rot_err = g.matrix_to_axis_angle((T_world_cur[:3, :3] @ T_true[:3, :3].T)[None]).norm()
        assert rot_err < 0.005


@pytest.mark.parametrize(
    "tgt, ref, match",
    [
        (torch.rand(1, 4, H, W), torch.rand(1, 3, H, W), "img_tgt must have shape"),
        (torch.rand(1, 3, H, W), torch.rand(1, 3, H, 32), "img_tgt and img_ref must have the same shape"),
        (torch.rand(1, 3, H, W), torch.full((1, 3, H, W), float("nan")), "img_ref contains NaN"),
        (torch.rand(1, 3, 0, W), torch.rand(1, 3, 0, W), "img_tgt is empty"),
        (torch.rand(1, 3, 48, W), torch.rand(1, 3, 48, W), "multiples of 32"),
    ],
)
def test_bad_input(net, tgt, ref, match):
    with pytest.raises(ValueError, match=match):
        net(tgt, ref)
