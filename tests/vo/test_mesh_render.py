"""vo.mesh_render: headless ray-cast pictures of a run's map. A red|blue quad seen by a camera with
fx != fy and an off-centre principal point pins the pinhole model, the pose convention
(T_world_cam), scvo's pixel centres (integer coordinates), the barycentric vertex colours and the
Lambert shade; write_mesh_png writes the two-panel PNG atomically."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from sequences.trajectory import Trajectory, write_tum_trajectory
from vo.mesh_render import RenderConfig, render_mesh, render_views, run_intrinsics, write_mesh_png

CFG = RenderConfig()
RED, BLUE = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)


def _rot_y(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def two_colour_quad():
    """x in [-1, 1], y in [-0.5, 0.5] at z = 2: the x < 0 half red, the x > 0 half blue (two quads
    with their own vertices, so the colours do not blend across x = 0)."""
    import open3d as o3d

    vertices, triangles, colours = [], [], []
    for x0, x1, colour in ((-1.0, 0.0, RED), (0.0, 1.0, BLUE)):
        i = len(vertices)
        vertices += [[x0, -0.5, 2.0], [x1, -0.5, 2.0], [x1, 0.5, 2.0], [x0, 0.5, 2.0]]
        triangles += [[i, i + 1, i + 2], [i, i + 2, i + 3]]
        colours += [colour] * 4
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.array(vertices)),
                                     o3d.utility.Vector3iVector(np.array(triangles, dtype=np.int32)))
    mesh.vertex_colors = o3d.utility.Vector3dVector(np.array(colours))
    return mesh


POSE = np.eye(4)
POSE[:3, :3] = _rot_y(8.0)
POSE[:3, 3] = (0.1, -0.05, -0.3)


def _normalised(p_world) -> np.ndarray:
    """x/z, y/z of a world point in the camera POSE (computed here, not by the module)."""
    R, t = POSE[:3, :3], POSE[:3, 3]
    p = R.T @ (np.asarray(p_world, float) - t)
    return p[:2] / p[2]


def _camera():
    """K (fx != fy, cx/cy off-centre) placing the quad's bottom edge point (0.5, 0.5, 2) at pixel
    (40, 30.3) and its right edge (vertical in the image: POSE only turns about y) at u = 50.3."""
    xp, yp = _normalised([0.5, 0.5, 2.0])
    xr, _ = _normalised([1.0, 0.0, 2.0])
    fx = 10.3 / (xr - xp)
    fy = 1.3 * fx
    K = np.array([[fx, 0.0, 40.0 - fx * xp], [0.0, fy, 30.3 - fy * yp], [0.0, 0.0, 1.0]])
    return K, 64, 48


def _expected(colour, K, u, v) -> np.ndarray:
    """Colour times the headlight Lambert term of the plane z = 2 (normal +-z) at pixel (u, v)."""
    ray = POSE[:3, :3] @ np.linalg.inv(K) @ np.array([u, v, 1.0])
    shade = CFG.ambient + (1 - CFG.ambient) * abs(ray[2]) / np.linalg.norm(ray)
    return np.asarray(colour) * shade * 255.0


@pytest.fixture(scope="module")
def rendered():
    K, w, h = _camera()
    return render_mesh(two_colour_quad(), K, POSE, w, h), K


def test_render_shape_and_background(rendered):
    image, K = rendered
    assert image.shape == (48, 64, 3) and image.dtype == np.uint8
    assert (image[47, 63] == CFG.background).all()  # below-right of the quad's corner


def test_edges_land_on_pixel_centres(rendered):
    """Integer pixel coordinates are pixel centres: the edges at 30.3 and 50.3 put pixels 30 and 50
    on the quad and 31 and 51 off it (Open3D's own rays go through u + 0.5 and would miss 50)."""
    image, K = rendered
    bg = np.asarray(CFG.background)
    assert not (image[30, 40] == bg).all() and (image[31, 40] == bg).all()
    row = int(round(K[1, 1] * _normalised([1.0, 0.0, 2.0])[1] + K[1, 2]))
    assert 0 <= row < 30
    assert not (image[row, 50] == bg).all() and (image[row, 51] == bg).all()


def test_vertex_colours_and_shading(rendered):
    image, K = rendered
    x0 = _normalised([0.0, 0.0, 2.0])
    u0 = K[0, 0] * x0[0] + K[0, 2]  # the red|blue seam
    v = int(round(K[1, 1] * x0[1] + K[1, 2]))
    u_blue, u_red = int(u0) + 4, int(u0) - 4
    assert u_red >= 0
    np.testing.assert_allclose(image[v, u_blue], _expected(BLUE, K, u_blue, v), atol=1.0)
    np.testing.assert_allclose(image[v, u_red], _expected(RED, K, u_red, v), atol=1.0)


def test_lambert_shade_of_a_tilted_surface():
    """The quad turned 60 deg about its vertical axis: shade = ambient + (1 - ambient) cos(angle
    between the view ray and the normal), so shape shows even on flat colour."""
    mesh = two_colour_quad().rotate(_rot_y(60.0), center=(0.0, 0.0, 2.0))
    K = np.array([[80.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]])
    image = render_mesh(mesh, K, np.eye(4), 64, 48)
    normal = _rot_y(60.0) @ np.array([0.0, 0.0, 1.0])
    for u, colour in ((40, BLUE), (24, RED)):
        ray = np.linalg.inv(K) @ np.array([u, 23, 1.0])
        shade = CFG.ambient + (1 - CFG.ambient) * abs(normal @ ray) / np.linalg.norm(ray)
        assert 0.55 < shade < 0.8  # well below 1: the term is not a no-op
        np.testing.assert_allclose(image[23, u], np.asarray(colour) * shade * 255.0, atol=1.0)


def test_empty_mesh_raises():
    import open3d as o3d

    K, w, h = _camera()
    with pytest.raises(ValueError, match="no triangles"):
        render_mesh(o3d.geometry.TriangleMesh(), K, POSE, w, h)


def _run_dir(tmp_path, mesh=None):
    import open3d as o3d

    run = tmp_path / "run"
    run.mkdir()
    if mesh is None:
        mesh = two_colour_quad()
    o3d.io.write_triangle_mesh(str(run / "mesh.ply"), mesh)
    poses = np.stack([POSE.copy() for _ in range(3)])
    poses[1, 0, 3] += 0.2
    poses[2, 0, 3] += 0.4
    write_tum_trajectory(run / "keyframes.txt", Trajectory(np.arange(3) * 0.1, poses))
    (run / "config.yaml").write_text("size:\n- 64\n- 48\n")
    return run


def test_write_mesh_png(tmp_path):
    run = _run_dir(tmp_path)
    path = write_mesh_png(run, size=(80, 60))
    assert path == run / "mesh.png"
    image = cv2.imread(str(path))
    assert image.shape == (60, 160, 3)
    assert sorted(p.name for p in run.iterdir()) == ["config.yaml", "keyframes.txt", "mesh.ply", "mesh.png"]
    bg = np.asarray(CFG.background[::-1])  # BGR
    for panel in (image[:, :80], image[:, 80:]):
        assert (np.abs(panel.astype(int) - bg).sum(axis=2) > 30).mean() > 0.05  # the quad is in view
    # panel (b) carries the camera path
    path_bgr = np.asarray(CFG.path_colour[::-1])
    assert (np.abs(image[:, 80:].astype(int) - path_bgr).sum(axis=2) < 40).any()


def test_write_mesh_png_empty_mesh_names_the_file(tmp_path):
    run = _run_dir(tmp_path)
    (run / "mesh.ply").write_text("ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
                                  "property float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n")
    with pytest.raises(ValueError, match=r"mesh\.ply: the mesh has no triangles"):
        write_mesh_png(run)
    assert not (run / "mesh.png").exists()


def test_write_mesh_png_missing_inputs(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such run folder"):
        write_mesh_png(tmp_path / "nope")
    with pytest.raises(FileNotFoundError, match=r"mesh\.ply: not found"):
        write_mesh_png(tmp_path)


def test_run_intrinsics(tmp_path):
    run = _run_dir(tmp_path)
    K, wh = run_intrinsics(run)  # config.yaml's size, 60 deg horizontal field of view
    assert wh == (64, 48)
    assert math.isclose(2 * math.degrees(math.atan(32 / K[0, 0])), 60.0) and K[1, 2] == 23.5
    sequence = {"K": [[100, 0, 30], [0, 90, 20], [0, 0, 1]], "size": [60, 40]}
    (run / "metrics.json").write_text(json.dumps({"sequence": sequence}))
    K, wh = run_intrinsics(run)  # a finished run's own K
    assert wh == (60, 40) and K[1, 1] == 90.0


def test_render_views_needs_poses():
    with pytest.raises(ValueError, match="no poses"):
        render_views(two_colour_quad(), np.zeros((0, 4, 4)))


def test_vertex_colours_are_interpolated_barycentrically():
    """One triangle with red, green and blue corners: a pixel's colour is the barycentric mix at the
    point its ray hits (a swapped barycentric pair would mix green and blue the wrong way)."""
    import open3d as o3d

    corners = np.array([[-1.0, -0.6, 2.0], [1.2, -0.4, 2.0], [-0.2, 0.9, 2.0]])
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(corners), o3d.utility.Vector3iVector([[0, 1, 2]]))
    mesh.vertex_colors = o3d.utility.Vector3dVector(np.eye(3))
    K = np.array([[70.0, 0.0, 30.0], [0.0, 55.0, 21.0], [0.0, 0.0, 1.0]])
    image = render_mesh(mesh, K, np.eye(4), 64, 48)
    for u, v in ((28, 18), (40, 15), (26, 33)):
        ray = np.linalg.inv(K) @ np.array([u, v, 1.0])
        hit = ray * 2.0 / ray[2]
        A = np.vstack([corners[:, :2].T, np.ones(3)])
        weights = np.linalg.solve(A, np.array([hit[0], hit[1], 1.0]))
        assert (weights > 0.1).all()  # well inside, every corner counts
        shade = CFG.ambient + (1 - CFG.ambient) / np.linalg.norm(ray)
        np.testing.assert_allclose(image[v, u], weights * shade * 255.0, atol=1.0)
