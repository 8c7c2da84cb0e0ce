"""`scvo render RUN_DIR`: the map PNG of a run folder; bad input is one stderr line and exit 2."""

from __future__ import annotations

import cv2
import numpy as np

from scvo.cli import main


def _tiny_run(tmp_path):
    import open3d as o3d

    from sequences.trajectory import Trajectory, write_tum_trajectory

    run = tmp_path / "run"
    run.mkdir()
    box = o3d.geometry.TriangleMesh.create_box(1.0, 1.0, 1.0).translate((-0.5, -0.5, 2.0))
    box.paint_uniform_color((0.2, 0.7, 0.3))
    o3d.io.write_triangle_mesh(str(run / "mesh.ply"), box)
    poses = np.stack([np.eye(4)] * 2)
    poses[1, 2, 3] = 0.3
    write_tum_trajectory(run / "keyframes.txt", Trajectory(np.array([0.0, 0.1]), poses))
    return run


def test_render_writes_the_png(tmp_path, capsys):
    run = _tiny_run(tmp_path)
    out = tmp_path / "figs" / "map.png"
    assert main(["render", str(run), "--out", str(out), "--size", "96x64"]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    image = cv2.imread(str(out))
    assert image.shape == (64, 192, 3)
    assert main(["render", str(run)]) == 0  # default: RUN_DIR/mesh.png
    assert (run / "mesh.png").is_file()


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("scvo: error: ")
    return err[0]


def test_render_missing_dir_exits_2(tmp_path, capsys):
    assert main(["render", str(tmp_path / "missing")]) == 2
    assert "missing: no such run folder" in _one_error_line(capsys)


def test_render_missing_mesh_exits_2(tmp_path, capsys):
    assert main(["render", str(tmp_path)]) == 2
    assert "mesh.ply: not found" in _one_error_line(capsys)


def test_render_bad_out_exits_2(tmp_path, capsys):
    assert main(["render", str(tmp_path), "--out", str(tmp_path / "map.jpg")]) == 2
    assert ".png" in _one_error_line(capsys)
