"""Output files of a VO run: an earlier run's outputs are refused unless overwriting, then removed
first; each file is complete or absent (a failed write leaves neither a partial nor a temporary file)."""

import os

import pytest

from vo import outputs


def test_a_folder_with_outputs_is_refused_and_cleared_only_when_asked(tmp_path):
    out = tmp_path / "run"
    assert outputs.prepare_out_dir(out) == out and out.is_dir()  # new folder: fine
    (out / "notes.txt").write_text("mine")  # not a run output: never touched, never a reason to refuse
    outputs.check_out_dir(out)
    (out / outputs.METRICS).write_text("{}")
    (out / outputs.MESH).write_text("old mesh")
    (out / ".mesh.partial.ply").write_text("half")
    with pytest.raises(outputs.OutputExistsError, match=r"metrics\.json.*--overwrite"):
        outputs.prepare_out_dir(out)
    assert (out / outputs.MESH).read_text() == "old mesh"  # the refusal touched nothing
    outputs.prepare_out_dir(out, overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]


def test_a_file_is_not_a_folder(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(NotADirectoryError):
        outputs.check_out_dir(f, overwrite=True)


def test_atomic_output_keeps_the_old_file_when_the_write_fails(tmp_path):
    target = tmp_path / "graph.json"
    outputs.write_json(target, {"a": float("nan")})
    assert target.read_text().strip().replace(" ", "").replace("\n", "") == '{"a":null}'
    with pytest.raises(outputs.OutputWriteError, match=r"graph\.json: could not be written"):
        with outputs.atomic_output(target) as tmp:
            assert tmp.suffix == ".json" and tmp.parent == tmp_path
            tmp.write_text("half")
            raise OSError(28, os.strerror(28))
    assert "null" in target.read_text()  # the previous complete file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["graph.json"]  # no temporary left
    # a non-OSError passes through unchanged, still without leftovers
    with pytest.raises(KeyError):
        with outputs.atomic_output(tmp_path / "x.txt") as tmp:
            tmp.write_text("x")
            raise KeyError("boom")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["graph.json"]


def test_no_space_is_named():
    assert outputs.describe_os_error(OSError(28, "No space left on device")) == "no space left on device"


def test_a_truncated_ply_is_recognised(tmp_path):
    """Open3D's writers report success on a full disk; the header's counts tell a short file."""
    import numpy as np
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=8)
    mesh.compute_vertex_normals()
    mesh.vertex_colors = o3d.utility.Vector3dVector(np.full((len(mesh.vertices), 3), 0.5))
    path = tmp_path / "m.ply"
    assert o3d.io.write_triangle_mesh(str(path), mesh)
    cloud = tmp_path / "c.ply"
    assert o3d.io.write_point_cloud(str(cloud), o3d.geometry.PointCloud(mesh.vertices))
    assert outputs.ply_complete(path) and outputs.ply_complete(cloud)
    data = path.read_bytes()
    for cut in (0, 100, len(data) - 1):
        path.write_bytes(data[:cut])
        assert not outputs.ply_complete(path), cut
