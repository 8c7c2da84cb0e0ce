"""Map evaluation: known offsets, incomplete maps, mover contamination, reference distances."""

import numpy as np
import open3d as o3d
import pytest

from vo.map_eval import evaluate_map


def plane(size=2.0, z=0.0, n=20):
    """A square (size x size) at height z, triangulated on an n x n grid."""
    xs = np.linspace(-size / 2, size / 2, n + 1)
    X, Y = np.meshgrid(xs, xs)
    v = np.stack([X.ravel(), Y.ravel(), np.full(X.size, z)], 1)
    idx = np.arange(X.size).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    tri = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(tri))


def room():
    m = o3d.geometry.TriangleMesh.create_box(4.0, 3.0, 2.5)
    m.translate([-2.0, -1.5, 0.0])
    return m.subdivide_midpoint(3)


def test_a_map_shifted_by_one_cm_has_one_cm_accuracy_and_completion():
    m = evaluate_map(plane(z=0.01), plane(), n_samples=50_000)
    assert m.accuracy_mean_cm == pytest.approx(1.0, abs=0.01)
    assert m.accuracy_median_cm == pytest.approx(1.0, abs=0.01)
    assert m.completion_mean_cm == pytest.approx(1.0, abs=0.01)
    assert m.precision == 1.0 and m.recall == 1.0 and m.fscore == 1.0
    m3 = evaluate_map(plane(z=0.03), plane(), n_samples=50_000, threshold=0.02)
    assert m3.precision == 0.0 and m3.recall == 0.0 and m3.fscore == 0.0
    assert m3.threshold_cm == pytest.approx(2.0)


def test_an_incomplete_map_has_worse_completion_but_the_same_accuracy():
    full = room()
    tri = np.asarray(full.triangles)
    v = np.asarray(full.vertices)
    keep = v[tri].mean(1)[:, 2] > 1e-6  # drop the floor
    partial = o3d.geometry.TriangleMesh(full.vertices, o3d.utility.Vector3iVector(tri[keep]))
    m_full = evaluate_map(full, full, n_samples=50_000)
    m_part = evaluate_map(partial, full, n_samples=50_000)
    assert m_full.accuracy_mean_cm < 1e-3 and m_full.completion_mean_cm < 1e-3
    assert m_part.accuracy_mean_cm < 1e-3
    assert m_part.completion_mean_cm > 10.0
    floor_share = 12.0 / full.get_surface_area()  # the floor is 4 x 3 m
    assert m_part.recall == pytest.approx(1 - floor_share, abs=0.03)
    assert m_part.fscore < m_full.fscore


def test_point_cloud_maps_agree_with_open3d_nearest_neighbour_distances():
    rng = np.random.default_rng(0)
    ref = room()
    pts = np.asarray(ref.sample_points_uniformly(20_000).points) + rng.normal(0, 0.01, (20_000, 3))
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    ref_pts = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(ref.sample_points_uniformly(30_000).points)))
    # reference given as points too: both directions are nearest-neighbour distances
    m = evaluate_map(cloud, ref_pts, n_samples=100_000)
    acc = np.asarray(cloud.compute_point_cloud_distance(ref_pts))
    comp = np.asarray(ref_pts.compute_point_cloud_distance(cloud))
    assert m.accuracy_mean_cm == pytest.approx(100 * acc.mean(), rel=1e-6)
    assert m.completion_median_cm == pytest.approx(100 * np.median(comp), rel=1e-6)
    assert m.precision == pytest.approx(np.mean(acc < 0.05), abs=1e-12)
    # against the mesh the accuracy is the exact surface distance: the noise's mean |N(0, 1 cm)|
    # along the normal, 0.8 cm
    m_mesh = evaluate_map(cloud, ref, n_samples=100_000)
    assert m_mesh.accuracy_mean_cm == pytest.approx(100 * 0.01 * np.sqrt(2 / np.pi), rel=0.05)


def test_mover_contamination_counts_ghost_geometry():
    static = room()
    mover = o3d.geometry.TriangleMesh.create_box(0.5, 0.5, 1.8)
    mover.translate([0.5, 0.0, 0.0])  # standing on the floor
    mover_points = np.asarray(mover.sample_points_uniformly(30_000).points)
    ghosted = static + mover
    m = evaluate_map(ghosted, static, n_samples=100_000, movers=mover_points)
    # the mover's share of the map's area, less its base which lies on the floor
    mover_area = mover.get_surface_area() - 0.25
    assert m.mover_fraction == pytest.approx(mover_area / ghosted.get_surface_area(), rel=0.05)
    assert m.mover_area_m2 == pytest.approx(mover_area, rel=0.05)
    assert m.mover_coverage > 0.98
    clean = evaluate_map(static, static, n_samples=100_000, movers=mover_points)
    assert clean.mover_fraction == 0.0 and clean.mover_samples == 0 and clean.mover_coverage == 0.0
    assert "mover contamination" in m.summary()


def test_files_and_bad_input(tmp_path):
    o3d.io.write_triangle_mesh(str(tmp_path / "ref.ply"), plane())
    o3d.io.write_triangle_mesh(str(tmp_path / "map.ply"), plane(z=0.02))
    m = evaluate_map(tmp_path / "map.ply", str(tmp_path / "ref.ply"), n_samples=20_000)
    assert m.accuracy_mean_cm == pytest.approx(2.0, abs=0.01)
    with pytest.raises(ValueError, match="not found"):
        evaluate_map(tmp_path / "missing.ply", plane())
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        evaluate_map(np.zeros((10, 2)), plane())
    with pytest.raises(ValueError, match="threshold"):
        evaluate_map(plane(), plane(), threshold=0)
    empty = evaluate_map(o3d.geometry.PointCloud(), plane(), n_samples=1000)
    assert empty.recall == 0.0 and np.isnan(empty.accuracy_mean_cm)
