"""open_sequence: format detection, every folder in the shared data, options, describe()."""

import json
import warnings

import numpy as np
import pytest

from sequences import (
    SequenceError,
    detect_format,
    open_sequence,
    read_kitti_trajectory,
    read_trajectory,
    read_tum_trajectory,
)


@pytest.mark.parametrize(
    "rel, fmt, frames, size, depth_scale, has_gt",
    [
        ("7scenes_redkitchen_0-499", "tum", 500, (640, 480), 1000.0, True),
        ("kitti07_0-159", "tum", 160, (1226, 370), None, True),
        ("davis_lady_running/lady-running", "folder", 65, (854, 480), None, False),
        ("davis_lady_running/lady-running.mp4", "video", 65, (854, 480), None, False),
    ],
)
def test_every_shared_sequence_opens(shared_data, rel, fmt, frames, size, depth_scale, has_gt):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # DAVIS has no intrinsics: guessed and announced
        seq = open_sequence(shared_data / rel)
    assert (seq.format, len(seq), seq.size) == (fmt, frames, size)
    d = seq.describe()
    assert d["depth_scale"] == depth_scale and d["frames"] == frames
    assert (seq.ground_truth is not None) == has_gt
    if has_gt:
        assert np.isfinite(seq.gt_poses).all()
    json.dumps(d)  # saved with every run
    f = seq[len(seq) // 2]
    assert f.image.shape == (size[1], size[0], 3) and f.K.shape == (3, 3)
    assert (f.depth is not None) == (depth_scale is not None)


def test_shared_trajectories_read_with_correct_counts(shared_data):
    root = shared_data / "trajectories"
    counts = {
        "freiburg1_xyz-groundtruth.txt": 3000,
        "freiburg1_xyz-rgbdslam.txt": 788,
        "freiburg1_xyz-rgbdslam_drift.txt": 788,
        "freiburg1_xyz-ORB_kf_mono.txt": 32,
        "fr2_desk_ORB.txt": 2893,
        "fr2_desk_ORB_kf_mono.txt": 157,
    }
    for name, n in counts.items():
        assert len(read_tum_trajectory(root / name)) == n, name
    fr2_gt = read_tum_trajectory(root / "fr2_desk_groundtruth.txt", allow_duplicate_stamps=True)
    assert len(fr2_gt) == 20957
    gt = read_kitti_trajectory(root / "KITTI_00_gt.txt", root / "KITTI_00_gt_times.txt")
    est = read_trajectory(root / "KITTI_00_ORB.txt", root / "KITTI_00_gt_times.txt")
    assert len(gt) == len(est) == 4541
    assert gt.timestamps[1] == pytest.approx(0.1037359)


def test_detect_format(shared_data, tmp_path):
    assert detect_format(shared_data / "7scenes_redkitchen_0-499")[0] == "tum"
    assert detect_format(shared_data / "7scenes_redkitchen_0-499" / "rgb.txt")[0] == "tum"
    assert detect_format(shared_data / "davis_lady_running" / "lady-running.mp4")[0] == "video"
    assert detect_format(shared_data / "davis_lady_running" / "lady-running")[0] == "folder"
    with pytest.raises(SequenceError, match=r"davis_lady_running: unknown sequence format.*would open: .*lady-running.mp4"):
        detect_format(shared_data / "davis_lady_running")
    with pytest.raises(SequenceError, match=r"cam.txt: unknown sequence format: a file must be a video"):
        detect_format(shared_data / "kitti07_0-159" / "cam.txt")
    with pytest.raises(SequenceError, match=r"nowhere: no such file or folder"):
        open_sequence(tmp_path / "nowhere")
    (tmp_path / "sequence.yaml").write_text("format: video\nrgb: clip.mp4\n")
    assert detect_format(tmp_path)[:2] == ("video", tmp_path / "clip.mp4")


def test_options_are_validated(shared_data):
    root = shared_data / "7scenes_redkitchen_0-499"
    for kwargs, needle in [
        ({"depth_sclae": 1000}, "unknown option 'depth_sclae'"),
        ({"size": (320,)}, "option size"),
        ({"size": (0, 10)}, "option size"),
        ({"stride": 0}, "option stride"),
        ({"image_dtype": "float64"}, "image_dtype"),
        ({"K": [1, 2, 3]}, "option K"),
        ({"depth_scale": -1}, "option depth_scale"),
        ({"end": 0}, "option end"),
        ({"format": "rosbag"}, "option format"),
    ]:
        with pytest.raises(SequenceError, match=needle):
            open_sequence(root, **kwargs)


def test_selection_slicing_and_views(shared_data):
    root = shared_data / "7scenes_redkitchen_0-499"
    seq = open_sequence(root, start=10, end=100, stride=3)
    assert len(seq) == 30
    np.testing.assert_allclose(seq.timestamps[:2], [10 / 30, 13 / 30], atol=1e-5)
    assert seq.frame_id(0) == "0.333333"
    view = seq[5:10]
    assert len(view) == 5 and view.frame_id(0) == seq.frame_id(5)
    np.testing.assert_array_equal(view.gt_poses, seq.gt_poses[5:10])
    np.testing.assert_array_equal(view[-1].image, seq[9].image)
    assert view[0].index == 0 and seq[-1].index == 29
    with pytest.raises(IndexError):
        seq[30]
    with pytest.raises(TypeError):
        seq["a"]


def test_resize_float_and_intrinsics(shared_data):
    root = shared_data / "7scenes_redkitchen_0-499"
    full = open_sequence(root, end=2)
    small = open_sequence(root, end=2, size=(320, 256), image_dtype="float32")
    assert small.size == (320, 256)
    f = small[0]
    assert f.image.shape == (256, 320, 3) and f.image.dtype == np.float32 and 0 <= f.image.min() and f.image.max() <= 1
    assert f.depth.shape == (256, 320)
    d = small.describe()
    assert d["crop_box"] == [20, 0, 600, 480]
    sx, sy = 320 / 600, 256 / 480
    K = full.K
    expected = np.array([[K[0, 0] * sx, 0, (K[0, 2] - 20 + 0.5) * sx - 0.5], [0, K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5], [0, 0, 1]])
    np.testing.assert_allclose(small.K, expected)
    np.testing.assert_allclose(f.K, small.K)
    # depth is subsampled (nearest), never averaged: every value exists in the full-resolution map
    full_depth = full[0].depth
    assert np.isin(f.depth, full_depth).all()
    # the stretched variant changes the aspect instead of cropping
    stretched = open_sequence(root, end=1, size=(320, 256), crop="none")
    assert stretched.describe()["crop_box"] == [0, 0, 640, 480] and stretched.K[0, 0] != stretched.K[1, 1]


def test_ground_truth_round_trips_through_a_tum_file(shared_data, tmp_path):
    from sequences import Trajectory, TumTrajectoryWriter, write_tum_trajectory

    seq = open_sequence(shared_data / "7scenes_redkitchen_0-499", load_depth=False, end=50)
    traj = Trajectory(seq.timestamps, seq.gt_poses)
    write_tum_trajectory(tmp_path / "gt.txt", traj, header=f"ground truth of {seq.name}")
    back = read_tum_trajectory(tmp_path / "gt.txt")
    np.testing.assert_allclose(back.T_world_cam, traj.T_world_cam, atol=1e-8)
    with TumTrajectoryWriter(tmp_path / "stream.txt") as w:
        for f in seq[:5]:
            w.write(f.timestamp, f.T_world_cam)
    assert len(read_tum_trajectory(tmp_path / "stream.txt")) == 5


def test_trajectory_writer_flushes_within_its_interval(tmp_path):
    import time

    from sequences import TumTrajectoryWriter

    T = np.eye(4)
    lines = lambda: [ln for ln in (tmp_path / "s.txt").read_text().splitlines() if not ln.startswith("#")]  # noqa: E731
    w = TumTrajectoryWriter(tmp_path / "s.txt", flush_interval_s=0.2)
    w.write(0.0, T)  # the first line after the header's flush waits for the interval
    assert lines() == []
    time.sleep(0.25)
    w.write(0.1, T)  # the interval has passed: both lines are flushed
    assert len(lines()) == 2
    w.write(0.2, T)
    w.close()  # close flushes what is buffered
    assert len(read_tum_trajectory(tmp_path / "s.txt")) == 3
    with TumTrajectoryWriter(tmp_path / "s.txt") as w0:  # 0: each line at once
        w0.write(0.0, T)
        assert len(lines()) == 1
    with pytest.raises(ValueError, match="flush_interval_s"):
        TumTrajectoryWriter(tmp_path / "t.txt", flush_interval_s=-1)
