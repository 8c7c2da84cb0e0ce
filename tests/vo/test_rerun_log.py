"""rerun logging: a saved .rrd holds what was logged (read back with rerun's own reader), on the
frame and time timelines; off mode does nothing. Tests only use save/off: no viewer is started,
so nothing can reach the network (rerun's analytics live in the viewer; CI=1 disables them too)."""

import numpy as np
import open3d as o3d
import pytest

from vo.rerun_log import RerunLogConfig, RerunLogger, parse_rerun_spec

W, H = 64, 48
K = np.array([[50.0, 0.0, 30.3], [0.0, 52.0, 22.7], [0.0, 0.0, 1.0]])


@pytest.fixture(autouse=True)
def no_analytics(monkeypatch):
    monkeypatch.setenv("CI", "1")


def read_rrd(path):
    """{entity path: [record batches]} via rerun's RrdReader."""
    import rerun.chunk as rc

    out = {}
    for chunk in rc.RrdReader(path).stream().to_chunks():
        out.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return out


def column(batches, name):
    vals = []
    for b in batches:
        if name in b.schema.names:
            vals += b.column(name).to_pylist()
    return vals


def pose(i):
    T = np.eye(4)
    c, s = np.cos(0.1 * i), np.sin(0.1 * i)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [0.1 * i, -0.2 * i, 0.05]
    return T


def test_save_mode_writes_everything_it_logged(tmp_path):
    path = tmp_path / "out" / "run.rrd"
    cfg = RerunLogConfig(depth_every=3, image_scale=0.5)
    with RerunLogger("save", path, cfg=cfg) as log:
        assert log.enabled
        for i in range(6):
            log.set_frame(i, 0.5 * i)
            depth = np.full((H, W), 1.5, np.float32)
            mask = np.zeros((H, W), bool)
            mask[10:20, 10:30] = True
            log.log_frame(np.full((H, W, 3), 100, np.uint8), K, pose(i), depth_m=depth, mask=mask)
            log.log_timings({"align": 2.0 + i, "fusion": 5.0})
        log.log_trajectory("estimated", np.stack([pose(i)[:3, 3] for i in range(6)]))
        log.log_trajectory("ground_truth", np.zeros((6, 3)))
        poses = {i: pose(i) for i in range(4)}
        log.log_graph(poses, [(0, 1, "odometry"), (1, 2, "odometry"), (2, 3, "odometry"), (0, 3, "loop")])
        mesh = o3d.geometry.TriangleMesh.create_box()
        mesh.compute_vertex_normals()
        mesh.paint_uniform_color([0.2, 0.4, 0.6])
        log.log_map(mesh, final=True)
        log.log_event("loop closure 3 -> 0 accepted")
    assert not log.enabled
    assert path.stat().st_size > 1000
    rrd = read_rrd(path)
    expected = {
        "/world/camera", "/world/camera/image", "/world/camera/image/depth", "/world/camera/image/mask",
        "/world/trajectory/estimated", "/world/trajectory/ground_truth", "/world/graph/keyframes",
        "/world/graph/odometry", "/world/graph/loop", "/world/map", "/timings/align", "/timings/fusion", "/log",
    }
    assert expected <= set(rrd)
    # camera poses, on both timelines
    cam = rrd["/world/camera"]
    assert sorted(column(cam, "frame")) == list(range(6))
    assert len(column(cam, "time")) == 6
    translations = np.array(column(cam, "Transform3D:translation")).reshape(6, 3)
    np.testing.assert_allclose(translations, [pose(i)[:3, 3] for i in range(6)], atol=1e-6)
    # depth and mask every 3rd frame, images every frame
    assert sorted(column(rrd["/world/camera/image/depth"], "frame")) == [0, 3]
    assert len(column(rrd["/world/camera/image/mask"], "SegmentationImage:buffer")) == 2
    assert len(column(rrd["/world/camera/image"], "EncodedImage:blob")) == 6
    # the pinhole follows the downscaled image: resolution halves, K scales with centres kept
    (res,) = column(rrd["/world/camera/image"], "Pinhole:resolution")[0]  # one instance per row
    assert list(res) == [W // 2, H // 2]
    (K_flat,) = column(rrd["/world/camera/image"], "Pinhole:image_from_camera")[0]
    K_logged = np.array(K_flat).reshape(3, 3).T  # stored column-major
    assert K_logged[0, 0] == pytest.approx(25.0) and K_logged[1, 1] == pytest.approx(26.0)
    assert K_logged[0, 2] == pytest.approx((30.3 + 0.5) * 0.5)  # rerun's pixel centres are at +0.5
    # graph: three odometry segments, one loop segment
    assert len(column(rrd["/world/graph/odometry"], "LineStrips3D:strips")[0]) == 3
    assert len(column(rrd["/world/graph/loop"], "LineStrips3D:strips")[0]) == 1
    assert sorted(column(rrd["/timings/align"], "Scalars:scalars")) == [[2.0 + i] for i in range(6)]
    assert len(column(rrd["/world/map"], "Mesh3D:vertex_positions")[0]) == 8


def test_off_mode_does_nothing(tmp_path):
    log = RerunLogger("off", tmp_path / "never.rrd")
    assert not log.enabled
    # garbage inputs prove nothing is even looked at
    log.set_frame(3, 0.1)
    log.log_frame("not an image", None, "not a pose", depth_m=object(), mask=object())
    log.log_timings({"align": "x"})
    log.log_trajectory("estimated", "nope")
    log.log_graph({0: None}, [(0, 1, "loop")])
    log.log_map(object(), final=True)
    log.log_event("nothing")
    assert not log.trajectory_due() and not log.map_due(20)
    log.close()
    assert list(tmp_path.iterdir()) == []


def test_due_helpers_follow_the_config(tmp_path):
    with RerunLogger("save", tmp_path / "r.rrd", cfg=RerunLogConfig(trajectory_every=4, map_every=5)) as log:
        due = []
        for i in range(9):
            log.set_frame(i, i / 10)
            due.append(log.trajectory_due())
        assert due == [True, False, False, False, True, False, False, False, True]
        assert [log.map_due(n) for n in (0, 4, 5, 10)] == [False, False, True, True]


def test_bad_modes_and_cli_specs():
    with pytest.raises(ValueError, match="mode"):
        RerunLogger("stream")
    with pytest.raises(ValueError, match="path"):
        RerunLogger("save")
    assert parse_rerun_spec(["save", "x.rrd"]) == ("save", "x.rrd")
    assert parse_rerun_spec("spawn") == ("spawn", None)
    assert parse_rerun_spec(None) == ("off", None)
    with pytest.raises(ValueError, match="FILE"):
        parse_rerun_spec(["save"])
    with pytest.raises(ValueError, match="no further"):
        parse_rerun_spec(["off", "x"])
    with pytest.raises(ValueError, match="save FILE"):
        parse_rerun_spec(["record"])
