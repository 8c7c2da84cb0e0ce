"""TSDF fusion of depth rendered from a known scene: geometry lands on the true surface, masked
movers stay out of the map, memory follows the scene and not the frame count."""

import numpy as np
import open3d as o3d
import open3d.core as o3c
import pytest

from vo.fusion import FusionConfig, TsdfFusion

W, H = 160, 120
K = np.array([[128.0, 0.0, 83.7], [0.0, 121.0, 57.2], [0.0, 0.0, 1.0]])  # asymmetric on purpose


def box(size, centre):
    m = o3d.geometry.TriangleMesh.create_box(*size)
    m.translate(np.asarray(centre, float) - np.asarray(size, float) / 2)
    return m


ROOM = box((4.0, 3.0, 2.5), (0.0, 0.0, 0.0))
TABLE = box((0.8, 0.6, 0.5), (0.6, 0.4, 0.6))


def look_at(eye, target, up=(0.0, -1.0, 0.0)) -> np.ndarray:
    """T_world_cam for an OpenCV camera (x right, y down, z forward) at eye looking at target."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(-np.asarray(up, float), z)  # y down means "up" is -y
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], 1)
    T[:3, 3] = eye
    return T


def render(meshes, T_world_cam):
    """z-depth (H, W) float32 (0 = no hit) and the index of the mesh hit (-1 = none)."""
    scene = o3d.t.geometry.RaycastingScene()
    for m in meshes:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    # Open3D casts pixel i's ray through i + 0.5 (corner convention); with the principal point
    # moved by +0.5, ray i goes through (i - cx) / fx: pixel centres at integer (u, v), like K.
    K_o3d = K.copy()
    K_o3d[:2, 2] += 0.5
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(o3c.Tensor(K_o3d), o3c.Tensor(np.linalg.inv(T_world_cam)), W, H)
    hit = scene.cast_rays(rays)
    t = hit["t_hit"].numpy()  # ray directions have camera z = 1, so t is the z-depth
    ids = hit["geometry_ids"].numpy().astype(np.int64)
    ok = np.isfinite(t)
    ids[~ok] = -1
    return np.where(ok, t, 0).astype(np.float32), ids


def poses(n=8):
    out = []
    for a in np.linspace(-0.6, 0.6, n):
        eye = np.array([-0.8 + 0.3 * np.sin(a), -0.6 + 0.4 * a, -0.3])
        out.append(look_at(eye, (0.6 + 0.5 * a, 0.4, 0.6)))
    return out


def colour(depth):
    img = np.zeros((*depth.shape, 3), np.uint8)
    img[..., 0] = 180
    img[..., 1] = np.clip(depth * 60, 0, 255).astype(np.uint8)
    return img


def surface_distance(meshes, points):
    scene = o3d.t.geometry.RaycastingScene()
    for m in meshes:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    return scene.compute_distance(o3c.Tensor(np.asarray(points, np.float32))).numpy()


def test_renderer_depth_matches_the_pinned_pixel_convention():
    # an oblique view of the z = +1.25 wall: depth changes across pixels, so a half-pixel shift
    # of the rays would show. Analytic depth with pixel centres at integer (u, v):
    T = look_at(np.array([0.3, -0.2, -0.5]), (1.0, 0.5, 1.25))
    depth, ids = render([ROOM], T)
    v, u = np.mgrid[0:H, 0:W].astype(float)
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    rays_world = rays_cam @ T[:3, :3].T
    t = (1.25 - T[2, 3]) / rays_world[..., 2]
    hit = T[:3, 3] + t[..., None] * rays_world
    on_wall = (np.abs(hit[..., 0]) < 1.95) & (np.abs(hit[..., 1]) < 1.45) & (t > 0)
    assert on_wall.sum() > 2000
    np.testing.assert_allclose(depth[on_wall], t[on_wall], atol=1e-4)


def test_fused_mesh_lies_on_the_true_surface():
    cfg = FusionConfig(voxel_size=0.03, depth_max=6.0)
    fusion = TsdfFusion(cfg)
    for T in poses():
        depth, _ = render([ROOM, TABLE], T)
        fusion.integrate(colour(depth), depth, K, T)
    mesh = fusion.extract_mesh()
    v = np.asarray(mesh.vertices)
    assert len(v) > 3000 and mesh.has_vertex_colors()
    dist = surface_distance([ROOM, TABLE], v)
    # a half-pixel error in the projection convention alone gives ~0.3 voxel here
    assert np.median(dist) < 0.1 * cfg.voxel_size
    assert np.percentile(dist, 95) < 0.5 * cfg.voxel_size
    # the table is in the map: vertices on its faces
    assert (surface_distance([TABLE], v) < 0.01).sum() > 300
    # colours come through (red channel 180/255)
    assert np.median(np.asarray(mesh.vertex_colors)[:, 0]) == pytest.approx(180 / 255, abs=0.02)
    cloud = fusion.extract_point_cloud()
    assert len(cloud.points) > 3000
    assert np.median(surface_distance([ROOM, TABLE], np.asarray(cloud.points))) < 0.1 * cfg.voxel_size


def test_extrinsic_is_world_to_camera():
    # one view from a rotated, translated camera: the wall must land where it is in the world
    T = look_at(np.array([0.5, -0.4, -0.6]), (0.9, 0.3, 1.25))
    depth, _ = render([ROOM], T)
    fusion = TsdfFusion(FusionConfig(voxel_size=0.03, depth_max=6.0))
    fusion.integrate(colour(depth), depth, K, T)
    v = np.asarray(fusion.extract_point_cloud().points)
    assert len(v) > 500
    assert np.median(surface_distance([ROOM], v)) < 0.01
    # passing the inverse (the classic mistake) would put it elsewhere
    wrong = TsdfFusion(FusionConfig(voxel_size=0.03, depth_max=6.0))
    wrong.integrate(colour(depth), depth, K, np.linalg.inv(T))
    v_wrong = np.asarray(wrong.extract_point_cloud().points)
    assert np.median(surface_distance([ROOM], v_wrong)) > 0.1


def moving_sequence():
    """Frames of the room with a box that moves across the table between frames."""
    out = []
    for k, T in enumerate(poses()):
        mover = box((0.3, 0.3, 0.3), (0.2 + 0.12 * k, 0.0, 0.3))
        depth, ids = render([ROOM, TABLE, mover], T)
        out.append((T, depth, ids == 2, mover))
    return out


def test_masked_mover_stays_out_of_the_map_and_unmasked_leaves_ghosts():
    seq = moving_sequence()
    assert all(mask.sum() > 100 for _, _, mask, _ in seq)  # the mover is really in view
    movers = [m for *_, m in seq]

    def ghost_points(use_mask):
        fusion = TsdfFusion(FusionConfig(voxel_size=0.03, depth_max=6.0))
        for T, depth, mask, _ in seq:
            fusion.integrate(colour(depth), depth, K, T, exclude_mask=mask if use_mask else None)
        v = np.asarray(fusion.extract_mesh().vertices)
        d_static = surface_distance([ROOM, TABLE], v)
        d_mover = surface_distance(movers, v)
        return int(((d_mover < 0.03) & (d_static > 0.03)).sum()), len(v)

    ghosts_masked, n_masked = ghost_points(True)
    ghosts_unmasked, _ = ghost_points(False)
    assert n_masked > 2000
    assert ghosts_unmasked > 300
    assert ghosts_masked <= 0.02 * ghosts_unmasked


def test_memory_follows_the_scene_not_the_frame_count():
    T = poses()[3]
    depth, _ = render([ROOM, TABLE], T)
    fusion = TsdfFusion(FusionConfig(voxel_size=0.03, depth_max=6.0))
    fusion.integrate(colour(depth), depth, K, T)
    blocks, capacity = fusion.num_blocks, fusion.capacity_bytes
    for _ in range(30):
        fusion.integrate(colour(depth), depth, K, T)
    assert fusion.num_blocks == blocks and fusion.capacity_bytes == capacity
    assert fusion.frames_integrated == 31


def test_median_depth_units_make_the_map_scale_free():
    # the same frames in "network units" (depth x 7.3, poses' translations x 7.3)
    s = 7.3
    metric = TsdfFusion(FusionConfig(units="median_depth", voxel_size=0.02, depth_max=3.0))
    scaled = TsdfFusion(FusionConfig(units="median_depth", voxel_size=0.02, depth_max=3.0))
    for T in poses(4):
        depth, _ = render([ROOM, TABLE], T)
        Ts = T.copy()
        Ts[:3, 3] *= s
        metric.integrate(colour(depth), depth, K, T)
        scaled.integrate(colour(depth), depth * s, K, Ts)
    assert scaled.voxel_size == pytest.approx(s * metric.voxel_size, rel=1e-5)
    assert abs(scaled.num_blocks - metric.num_blocks) <= 0.02 * metric.num_blocks
    v_m = np.asarray(metric.extract_point_cloud().points)
    v_s = np.asarray(scaled.extract_point_cloud().points) / s
    assert abs(len(v_m) - len(v_s)) <= 0.02 * len(v_m)
    assert np.median(surface_distance([ROOM, TABLE], v_s)) < 0.3 * metric.voxel_size


def test_save_writes_mesh_and_cloud(tmp_path):
    T = poses()[0]
    depth, _ = render([ROOM, TABLE], T)
    fusion = TsdfFusion(FusionConfig(voxel_size=0.05, depth_max=6.0))
    fusion.integrate(colour(depth), depth, K, T)
    fusion.save(tmp_path / "map" / "mesh.ply", tmp_path / "map" / "cloud.ply")
    mesh = o3d.io.read_triangle_mesh(str(tmp_path / "map" / "mesh.ply"))
    cloud = o3d.io.read_point_cloud(str(tmp_path / "map" / "cloud.ply"))
    assert len(mesh.triangles) > 100 and len(cloud.points) > 100


def test_empty_map_and_bad_input():
    fusion = TsdfFusion()
    assert len(fusion.extract_mesh().vertices) == 0 and fusion.num_blocks == 0
    depth = np.zeros((H, W), np.float32)
    fusion.integrate(np.zeros((H, W, 3), np.uint8), depth, K, np.eye(4))  # nothing valid: no error
    assert fusion.num_blocks == 0
    with pytest.raises(ValueError, match="image"):
        fusion.integrate(np.zeros((H, W + 1, 3), np.uint8), depth, K, np.eye(4))
    with pytest.raises(ValueError, match="exclude_mask"):
        fusion.integrate(np.zeros((H, W, 3), np.uint8), depth, K, np.eye(4), exclude_mask=np.zeros((2, 2), bool))
    with pytest.raises(ValueError, match="K"):
        fusion.integrate(np.zeros((H, W, 3), np.uint8), depth, np.eye(4), np.eye(4))
    with pytest.raises(ValueError, match="depth_min"):
        TsdfFusion(FusionConfig(depth_min=5.0, depth_max=4.0))
