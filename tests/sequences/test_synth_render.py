"""Renderer conventions on hand-made scenes: z-depth with pixel centres at integer coordinates and an
asymmetric K, view-independent shading, textures glued to moving bodies, exact mover masks."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sequences.synth import MoverModel, Renderer, StaticScene, Surface, SynthConfig, build_mover, intrinsics
from sequences.synth.noise import ValueNoise
from sequences.synth.scene import box_mesh, quad_mesh
from sequences.synth.textures import KINDS, Texture, evaluate_texture, random_texture

CFG = SynthConfig(width=64, height=48, movers=1, principal_offset=(0.07, -0.05), rgb_noise_std=0.0)


def _scene(surfaces, textures, rng) -> StaticScene:
    return StaticScene(surfaces, textures, (10.0, 10.0, 3.0), np.array([-4.0, -4.0]), np.array([4.0, 4.0]), [], ValueNoise(rng))


def _room(rng) -> StaticScene:
    """A floor and a far wall with textures, the wall in the plane x = 4 (world z up)."""
    textures = [random_texture(rng, "tiles", "floor"), random_texture(rng, "marble", "wall")]
    floor = Surface("floor", *quad_mesh([(-5, -5, 0), (5, -5, 0), (5, 5, 0), (-5, 5, 0)]), 0)
    wall = Surface("wall", *quad_mesh([(4, -5, 0), (4, 5, 0), (4, 5, 3), (4, -5, 3)]), 1)
    return _scene([floor, wall], textures, rng)


def _look(position, yaw=0.0, pitch_down=0.0) -> np.ndarray:
    """T_world_cam of a camera at ``position`` looking along world +x rotated by yaw, tilted down."""
    R0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # cam x,y,z in world
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    cp, sp = np.cos(-pitch_down), np.sin(-pitch_down)
    Rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    T = np.eye(4)
    T[:3, :3] = Rz @ R0 @ Rx
    T[:3, 3] = position
    return T


def test_depth_is_z_with_integer_pixel_centres_and_asymmetric_K():
    rng = np.random.default_rng(0)
    K = intrinsics(CFG)
    assert K[0, 2] != (CFG.width - 1) / 2 and K[1, 2] != (CFG.height - 1) / 2
    # a fronto-parallel wall 2 m ahead: z-depth is 2 at every pixel (the ray length is not)
    tex = [random_texture(rng, "speckle", "wall")]
    wall = Surface("wall", *quad_mesh([(2, -9, -9), (2, 9, -9), (2, 9, 9), (2, -9, 9)]), 0)
    r = Renderer(_scene([wall], tex, rng), [], K, CFG)
    assert np.all(r.rays_cam[:, 2] == 1)
    f = r.render_frame(_look((0, 0, 0)), [])
    np.testing.assert_allclose(f.depth, 2.0, rtol=1e-6)
    assert not f.mask.any() and np.all(f.surface == 0)

    # a slanted plane n . X = d in the camera frame: z(u, v) = d / (n . K^-1 [u, v, 1])
    n_cam = np.array([0.3, -0.2, -1.0]) / np.linalg.norm([0.3, -0.2, -1.0])
    d = -2.5
    T = _look((0.1, -0.2, 0.3), yaw=0.2, pitch_down=0.1)
    # the plane in world: points X_w with (R^T n_cam) . (X_w - t) = d
    n_w = T[:3, :3] @ n_cam
    centre = T[:3, 3] + T[:3, :3] @ (n_cam * d)
    a = np.cross(n_w, [0, 0, 1.0])
    a /= np.linalg.norm(a)
    b = np.cross(n_w, a)
    corners = [centre + 20 * (sa * a + sb * b) for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    plane = Surface("plane", *quad_mesh(corners), 0)
    f = Renderer(_scene([plane], tex, rng), [], K, CFG).render_frame(T, [])
    v, u = np.mgrid[0 : CFG.height, 0 : CFG.width]
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T
    expected = d / (rays @ n_cam)
    np.testing.assert_allclose(f.depth, expected, rtol=2e-5)


def test_a_box_corner_projects_where_K_says():
    rng = np.random.default_rng(1)
    K = intrinsics(CFG)
    tex = [random_texture(rng, "checks", "any"), random_texture(rng, "speckle", "wall")]
    # a box whose near-left-top corner is at camera coordinates (-0.3, -0.2, 2.0)
    T = _look((0, 0, 1.0))
    corner_cam = np.array([-0.3, -0.2, 2.0])
    corner_w = T[:3, :3] @ corner_cam + T[:3, 3]
    # world: x forward, y left, z up; the box extends forward, to the right (-y) and down (-z)
    box = Surface("box", *box_mesh((0.5, 0.6, 0.5), corner_w + np.array([0.25, -0.3, -0.25])), 0)
    back = Surface("back", *quad_mesh([(6, -9, -9), (6, 9, -9), (6, 9, 9), (6, -9, 9)]), 1)
    f = Renderer(_scene([box, back], tex, rng), [], K, CFG).render_frame(T, [])
    uv = K @ corner_cam
    u0, v0 = uv[:2] / uv[2]
    on_box = f.surface == 0
    cols = np.flatnonzero(on_box.any(0))
    rows = np.flatnonzero(on_box.any(1))
    # pixel centres at integers: the first covered column/row is the first centre past the corner
    assert cols[0] == int(np.ceil(u0)) and rows[0] == int(np.ceil(v0))
    assert f.depth[rows[0], cols[0]] == pytest.approx(2.0, abs=1e-5)


def test_shading_is_view_independent():
    """Orbit the camera about the floor normal through a floor point: the point keeps its pixel,
    distance and incidence, the view changes, and its colour must not."""
    rng = np.random.default_rng(2)
    scene = _room(rng)
    K = intrinsics(CFG)
    r = Renderer(scene, [], K, CFG)
    T_a = _look((-1.0, 0.3, 1.4), yaw=0.1, pitch_down=0.5)
    f_a = r.render_frame(T_a, [])
    floor_pix = np.argwhere(f_a.surface == 0)
    assert len(floor_pix) > 100
    for angle in (0.4, -0.7, 1.5):
        # a pixel on the floor and its world point
        row, col = floor_pix[len(floor_pix) // 2]
        X = T_a[:3, :3] @ (np.linalg.inv(K) @ np.array([col, row, 1.0]) * f_a.depth[row, col]) + T_a[:3, 3]
        c, s = np.cos(angle), np.sin(angle)
        Rn = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        T_b = np.eye(4)
        T_b[:3, :3] = Rn @ T_a[:3, :3]
        T_b[:3, 3] = X + Rn @ (T_a[:3, 3] - X)
        f_b = r.render_frame(T_b, [])
        assert f_b.surface[row, col] == 0
        assert f_b.depth[row, col] == pytest.approx(f_a.depth[row, col], rel=1e-5)
        assert np.abs(f_b.rgb[row, col].astype(int) - f_a.rgb[row, col]).max() <= 1
        assert np.abs(f_b.rgb.astype(int) - f_a.rgb).mean() > 5  # the rest of the view did change


def test_mover_texture_moves_with_the_mover():
    rng = np.random.default_rng(3)
    scene = _room(rng)
    mover = build_mover(CFG, rng)
    r = Renderer(scene, [mover], intrinsics(CFG), CFG)
    T_cam = _look((-1.0, 0.0, 1.2), pitch_down=0.15)
    T_mover = np.eye(4)
    T_mover[:3, 3] = (1.5, 0.1, 0.0)
    c, s = np.cos(0.6), np.sin(0.6)
    T_mover[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    f1 = r.render_frame(T_cam, [T_mover])
    shift = np.eye(4)
    shift[:3, 3] = (0.4, -0.7, 0.0)  # camera and mover move together: the mover looks the same
    f2 = r.render_frame(shift @ T_cam, [shift @ T_mover])
    assert f1.mask.sum() > 200
    np.testing.assert_array_equal(f1.mask, f2.mask)
    np.testing.assert_allclose(f1.depth[f1.mask], f2.depth[f2.mask], atol=1e-5)
    assert np.abs(f1.rgb[f1.mask].astype(int) - f2.rgb[f2.mask]).max() <= 1
    assert np.abs(f1.rgb[~f1.mask].astype(int) - f2.rgb[~f2.mask]).mean() > 5  # the floor did not come along


def _long_box_mover(rng) -> MoverModel:
    """Not a person: a 2 m long box, so that seen lengthwise from beside it, its near-plane clipped
    projection reaches much further across the image than its far corners do."""
    tex = [random_texture(rng, "checks", "fabric")]
    return MoverModel([Surface("long", *box_mesh((2.0, 0.2, 1.7), (0.0, 0.0, 0.85)), 0)], tex, (0.2, 2.0, 1.7))


@pytest.mark.parametrize(
    "offset, long_box",
    [((0.1, -0.35), False), ((0.12, 0.4), False), ((0.1, 0.33), False), ((0.5, 0.4), True), ((0.45, -0.45), True)],
)
def test_mover_mask_exact_even_beside_the_camera(offset, long_box):
    """A mover straddling the camera's plane (some of its box behind the camera) is still cast
    where it is seen: compare with one ray cast of the mover mesh placed in the world."""
    import open3d as o3d

    rng = np.random.default_rng(4)
    scene = _room(rng)
    mover = _long_box_mover(rng) if long_box else build_mover(CFG, rng)
    K = intrinsics(CFG)
    r = Renderer(scene, [mover], K, CFG)
    T_cam = _look((0.0, 0.0, 1.3), yaw=0.0)
    T_mover = np.eye(4)
    T_mover[:3, 3] = (offset[0], offset[1], 0.0)
    f = r.render_frame(T_cam, [T_mover])
    rs = o3d.t.geometry.RaycastingScene()
    for s in scene.surfaces:
        rs.add_triangles(s.world_vertices(), s.triangles.astype(np.uint32))
    ids = []
    for s in mover.surfaces:
        ids.append(rs.add_triangles((s.vertices + T_mover[:3, 3]).astype(np.float32), s.triangles.astype(np.uint32)))
    v, u = np.mgrid[0 : CFG.height, 0 : CFG.width]
    d = (np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1) @ np.linalg.inv(K).T) @ T_cam[:3, :3].T
    rays = np.concatenate([np.broadcast_to(T_cam[:3, 3], d.shape), d], 1).astype(np.float32)
    ans = rs.cast_rays(o3d.core.Tensor(rays))
    expected = np.isin(ans["geometry_ids"].numpy(), ids).reshape(f.mask.shape)
    assert expected.sum() > 20
    T_cam_mover = np.linalg.inv(T_cam) @ T_mover
    assert (mover.body_vertices() @ T_cam_mover[:3, :3].T + T_cam_mover[:3, 3])[:, 2].min() < 0  # partly behind
    np.testing.assert_array_equal(f.mask, expected)
    np.testing.assert_allclose(f.depth, ans["t_hit"].numpy().reshape(f.depth.shape), rtol=1e-5)


def test_textures_have_multi_scale_detail_and_do_not_alias():
    rng = np.random.default_rng(5)
    noise = ValueNoise(rng)
    for kind in KINDS:
        tex = random_texture(rng, kind, "any")
        for fp in (0.004, 0.02, 0.06):  # pixel footprints: near, ~2 m, far at 320x240
            x = np.arange(0, 3.0, fp, dtype=np.float32)
            y = np.full_like(x, 0.37)
            f = lambda xx: evaluate_texture(tex, noise, xx, y[: len(xx)], np.full(len(xx), fp, np.float32)).mean(1)
            a, half = f(x), f(x + np.float32(fp / 2))
            # detail: neighbouring pixels differ (gradients for alignment) ...
            assert np.abs(np.diff(a)).mean() > 0.01, (kind, fp)
            # ... but sub-pixel shifts are predictable from the pixels (no aliasing): interpolating
            # neighbours explains most of what a half-pixel shift changes
            interp = 0.5 * (a[:-1] + a[1:])
            assert np.abs(half[:-1] - interp).mean() < 0.6 * np.abs(np.diff(a)).mean(), (kind, fp)


def test_texture_is_deterministic_and_rejects_unknown_kinds():
    a = random_texture(np.random.default_rng(9), "planks", "wood")
    b = random_texture(np.random.default_rng(9), "planks", "wood")
    assert dataclasses.astuple(a)[0] == dataclasses.astuple(b)[0] and np.array_equal(a.color_a, b.color_a)
    with pytest.raises(ValueError, match="unknown texture kind"):
        random_texture(np.random.default_rng(0), "velvet")
    bad = Texture("velvet", a.color_a, a.color_b, 0.1, 0.5, (0.0, 0.0))
    with pytest.raises(ValueError, match="unknown texture kind"):
        evaluate_texture(bad, ValueNoise(np.random.default_rng(0)), np.zeros(3, np.float32), np.zeros(3, np.float32), np.ones(3, np.float32))
