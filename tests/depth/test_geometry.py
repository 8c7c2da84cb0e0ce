"""Pins the geometry conventions: pixel centres, warp direction, pose vectors, normals, resizing."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from scipy.spatial.transform import Rotation

from depth import geometry as g

# Asymmetric on purpose: fx != fy, principal point off-centre, so transposed conventions fail.
K_ASYM = torch.tensor([[60.0, 0.0, 17.3], [0.0, 45.0, 9.6], [0.0, 0.0, 1.0]])
H, W = 20, 32


def _texture(h, w, seed=0):
    gen = torch.Generator().manual_seed(seed)
    return torch.rand(1, 3, h, w, generator=gen)


def test_identity_warp_reproduces_image():
    img = _texture(H, W)
    depth = torch.full((1, 1, H, W), 2.0)
    warped, valid = g.inverse_warp(img, depth, torch.eye(4)[None], K_ASYM)
    assert valid.all()
    torch.testing.assert_close(warped, img, atol=1e-5, rtol=0)


def test_one_pixel_translation_shifts_by_exactly_one_pixel():
    # Plane at depth Z; p_ref = p_tgt + (Z/fx, 0, 0) moves every point +1 px in u in the reference,
    # so the target synthesised from the reference is the reference shifted left by one column.
    Z = 3.0
    img_ref = _texture(H, W, seed=1)
    depth = torch.full((1, 1, H, W), Z)
    T_ref_tgt = torch.eye(4)[None].clone()
    T_ref_tgt[0, 0, 3] = Z / K_ASYM[0, 0]
    warped, valid = g.inverse_warp(img_ref, depth, T_ref_tgt, K_ASYM)
    torch.testing.assert_close(warped[..., :-1], img_ref[..., 1:], atol=1e-5, rtol=0)
    assert valid[..., :-1].all() and not valid[..., -1].any()
    # and the same in v with fy
    T_ref_tgt = torch.eye(4)[None].clone()
    T_ref_tgt[0, 1, 3] = 2 * Z / K_ASYM[1, 1]
    warped, valid = g.inverse_warp(img_ref, depth, T_ref_tgt, K_ASYM)
    torch.testing.assert_close(warped[..., :-2, :], img_ref[..., 2:, :], atol=1e-5, rtol=0)


def _render_plane(K, T_cam_world, h, w):
    """Ray-cast the plane z_world = 4 + 0.3 x_world with a smooth texture; returns (image, depth)."""
    pix = g.pixel_grid(h, w, dtype=torch.float64)
    rays_cam = torch.linalg.inv(K.double()) @ pix  # (3, HW), z = 1
    T_world_cam = torch.linalg.inv(T_cam_world.double())
    R, t = T_world_cam[:3, :3], T_world_cam[:3, 3:]
    d = R @ rays_cam  # ray directions in world, per unit depth
    # plane: z - 0.3 x = 4 -> (t_z + s d_z) - 0.3 (t_x + s d_x) = 4
    s = (4 - t[2] + 0.3 * t[0]) / (d[2] - 0.3 * d[0])
    X = t + s * d
    tex = torch.stack([torch.sin(3 * X[0]) * 0.5 + 0.5, torch.cos(2 * X[1]) * 0.5 + 0.5, torch.sin(X[0] + X[1])])
    return tex.reshape(1, 3, h, w), s.reshape(1, 1, h, w)  # s is the depth since rays have z = 1


def test_known_motion_warp_matches_rendered_target():
    h, w = 48, 64
    K = torch.tensor([[70.0, 0.0, 30.2], [0.0, 55.0, 25.7], [0.0, 0.0, 1.0]], dtype=torch.float64)
    T_tgt_world = torch.eye(4, dtype=torch.float64)
    T_ref_world = torch.eye(4, dtype=torch.float64)
    T_ref_world[:3, :3] = torch.from_numpy(Rotation.from_rotvec([0.02, -0.05, 0.03]).as_matrix())
    T_ref_world[:3, 3] = torch.tensor([0.15, -0.05, 0.1])
    img_tgt, depth_tgt = _render_plane(K, T_tgt_world, h, w)
    img_ref, _ = _render_plane(K, T_ref_world, h, w)
    T_ref_tgt = (T_ref_world @ torch.linalg.inv(T_tgt_world))[None]
    warped, valid = g.inverse_warp(img_ref, depth_tgt, T_ref_tgt, K[None])
    m = valid.bool().expand_as(warped)
    assert m.float().mean() > 0.7
    err = (warped - img_tgt).abs()[m]
    assert err.mean() < 2e-3 and err.max() < 2e-2
    # The wrong direction (T_tgt_ref) must not match: the test can fail.
    warped_bad, valid_bad = g.inverse_warp(img_ref, depth_tgt, g.invert_pose(T_ref_tgt), K[None])
    mb = (valid_bad.bool() & valid.bool()).expand_as(warped)
    assert (warped_bad - img_tgt).abs()[mb].mean() > 10 * err.mean()


def test_backproject_matches_kornia():
    kornia_depth = pytest.importorskip("kornia.geometry.depth")
    depth = torch.rand(2, 1, H, W) * 5 + 0.5
    ours = g.backproject(depth, K_ASYM)
    ref = kornia_depth.depth_to_3d_v2(depth[:, 0], K_ASYM[None].expand(2, 3, 3)).permute(0, 3, 1, 2)
    torch.testing.assert_close(ours, ref, atol=1e-5, rtol=1e-5)


def test_project_inverts_backproject():
    depth = torch.rand(1, 1, H, W) * 5 + 0.5
    pix, z = g.project(g.backproject(depth, K_ASYM), K_ASYM)
    grid = g.pixel_grid(H, W).reshape(3, H, W)[:2][None]
    torch.testing.assert_close(pix, grid, atol=1e-4, rtol=0)
    torch.testing.assert_close(z, depth)


def test_inverse_warp_gradcheck():
    torch.manual_seed(0)
    h, w = 5, 6
    K = torch.tensor([[5.0, 0, 2.3], [0, 4.0, 1.8], [0, 0, 1]], dtype=torch.float64)
    img = torch.rand(1, 2, h, w, dtype=torch.float64, requires_grad=True)
    depth = (torch.rand(1, 1, h, w, dtype=torch.float64) + 2).requires_grad_()
    vec = torch.tensor([[0.01, -0.02, 0.015, 0.01, 0.02, -0.01]], dtype=torch.float64, requires_grad=True)

    def fn(img, depth, vec):
        warped, valid = g.inverse_warp(img, depth, g.pose_vec_to_mat(vec), K)
        return warped * valid

    assert torch.autograd.gradcheck(fn, (img, depth, vec), eps=1e-6, atol=1e-5)


def test_pose_vec_round_trip_and_matches_scipy():
    torch.manual_seed(0)
    vec = torch.randn(16, 6, dtype=torch.float64)
    vec[:, 3:] *= 0.8
    vec[0, 3:] = 0  # identity rotation
    vec[1, 3:] = 1e-6  # tiny angle takes the Taylor branch
    T = g.pose_vec_to_mat(vec)
    R_ref = Rotation.from_rotvec(vec[:, 3:].numpy()).as_matrix()
    np.testing.assert_allclose(T[:, :3, :3].numpy(), R_ref, atol=1e-12)
    torch.testing.assert_close(g.mat_to_pose_vec(T), vec, atol=1e-10, rtol=0)
    torch.testing.assert_close(T @ g.invert_pose(T), torch.eye(4, dtype=torch.float64).expand(16, 4, 4))


def test_axis_angle_near_pi_round_trip():
    vec = torch.tensor([[0.0, 0, 0, 0, 3.14159, 0], [0, 0, 0, 1.2, -1.5, 2.1]], dtype=torch.float64)
    vec[1, 3:] *= (np.pi - 1e-5) / vec[1, 3:].norm()
    T = g.pose_vec_to_mat(vec)
    torch.testing.assert_close(g.pose_vec_to_mat(g.mat_to_pose_vec(T)), T, atol=1e-6, rtol=0)


def test_axis_angle_gradcheck_near_zero():
    v = torch.tensor([[1e-5, -2e-5, 3e-5], [0.3, -0.2, 0.1]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(g.axis_angle_to_matrix, (v,))


def test_normals_of_a_plane_are_constant_and_face_the_camera():
    # tilted plane z = 4 + 0.3 x (camera frame), depth from ray casting
    K = K_ASYM.double()
    _, depth = _render_plane(K, torch.eye(4, dtype=torch.float64), H, W)
    n = g.depth_to_normals(depth, K[None])
    expected = torch.tensor([0.3, 0.0, -1.0], dtype=torch.float64)
    expected = expected / expected.norm()
    torch.testing.assert_close(n, expected.view(1, 3, 1, 1).expand_as(n), atol=1e-6, rtol=0)


def test_scale_intrinsics_matches_interpolate():
    # a ramp image whose value is its own u coordinate; resized, value at u' must be the u K' says
    w0, w1 = 40, 25
    ramp = torch.arange(w0, dtype=torch.float64).view(1, 1, 1, w0).expand(1, 1, 4, w0)
    resized = F.interpolate(ramp, size=(4, w1), mode="bilinear", align_corners=False)
    K = torch.tensor([[30.0, 0, 19.5], [0, 30.0, 1.5], [0, 0, 1]], dtype=torch.float64)
    K1 = g.scale_intrinsics(K, w1 / w0, 1.0)
    u1 = torch.arange(w1, dtype=torch.float64)
    # the old pixel each new pixel looks at: invert u' = (u + 0.5) sx - 0.5
    u0_from_K = (u1 - K1[0, 2]) / K1[0, 0] * K[0, 0] + K[0, 2]
    inner = slice(1, -1)  # interpolate clamps at the borders
    torch.testing.assert_close(resized[0, 0, 0, inner], u0_from_K[inner], atol=1e-9, rtol=0)


def test_bad_shapes_are_value_errors():
    with pytest.raises(ValueError, match="depth"):
        g.backproject(torch.ones(1, 2, 4, 4), K_ASYM)
    with pytest.raises(ValueError, match="matrix"):
        g.backproject(torch.ones(1, 1, 4, 4), torch.eye(4))
    with pytest.raises(ValueError, match="pose vector"):
        g.pose_vec_to_mat(torch.zeros(2, 7))


def test_reproject_points_equals_reproject():
    depth = torch.rand(2, 1, H, W) * 3 + 1
    T = g.pose_vec_to_mat(torch.tensor([[0.1, -0.05, 0.02, 0.01, 0.03, -0.02], [0.0, 0.2, -0.1, 0.0, -0.02, 0.01]]))
    a = g.reproject(depth, T, K_ASYM)
    b = g.reproject_points(g.backproject(depth, K_ASYM), T, K_ASYM)
    for name in ("grid", "pix", "depth_in_ref", "valid"):
        torch.testing.assert_close(getattr(b, name), getattr(a, name), rtol=0, atol=0)
    assert 0 < a.valid.mean() < 1  # some points leave the view, so the mask is exercised
