"""KITTI odometry layout, built in tmp_path from the real KITTI-07 images, calib and poses."""

import os

import numpy as np
import pytest

from sequences import SequenceError, open_sequence
from sequences.intrinsics import K_from_params, kitti_camera_from_P, read_kitti_calib
from sequences.trajectory import read_kitti_trajectory

N = 8


def make_kitti(shared_data, tmp_path, cameras=(0,), n=N):
    src = shared_data / "kitti07_0-159"
    seq_dir = tmp_path / "dataset" / "sequences" / "07"
    images = sorted((src / "rgb").iterdir(), key=lambda p: float(p.stem))[:n]
    for cam in cameras:
        (seq_dir / f"image_{cam}").mkdir(parents=True)
        for i, p in enumerate(images):
            os.symlink(p, seq_dir / f"image_{cam}" / f"{i:06d}.png")
    os.symlink(src / "calib.txt", seq_dir / "calib.txt")
    times = (src / "times.txt").read_text().splitlines()[:n]
    (seq_dir / "times.txt").write_text("\n".join(times) + "\n")
    # KITTI's poses/07.txt: the 12 pose columns of the with-time file
    rows = [line.split()[1:] for line in (src / "poses_07_kitti_with_time.txt").read_text().splitlines()[:n]]
    (tmp_path / "dataset" / "poses").mkdir()
    (tmp_path / "dataset" / "poses" / "07.txt").write_text("\n".join(" ".join(r) for r in rows) + "\n")
    return seq_dir, src


def test_kitti_layout_gray(shared_data, tmp_path):
    seq_dir, src = make_kitti(shared_data, tmp_path)
    seq = open_sequence(seq_dir)
    assert seq.format == "kitti" and len(seq) == N and seq.size == (1226, 370)
    np.testing.assert_allclose(seq.K, K_from_params(707.0912, 707.0912, 601.8873, 183.1104))
    assert "calib.txt P0" in seq.describe()["K_source"]
    times = np.loadtxt(seq_dir / "times.txt")
    np.testing.assert_allclose(seq.timestamps, times)
    gt = read_kitti_trajectory(src / "poses_07_kitti_with_time.txt")
    assert seq.describe()["ground_truth"]["file"].endswith("poses/07.txt")
    np.testing.assert_allclose(seq.gt_poses, gt.T_world_cam[:N], atol=1e-9)
    f = seq[3]
    assert f.image.shape == (370, 1226, 3) and (f.image[..., 0] == f.image[..., 2]).all()
    assert seq.frame_id(3) == "000003"
    np.testing.assert_allclose(f.T_world_cam, gt.T_world_cam[3], atol=1e-9)


def test_kitti_colour_camera_is_preferred_and_gt_moved_to_it(shared_data, tmp_path):
    seq_dir, src = make_kitti(shared_data, tmp_path, cameras=(0, 2))
    seq = open_sequence(seq_dir)
    assert seq.describe()["kitti_camera"] == 2 and "image_2" in seq.image_path(0)
    P = read_kitti_calib(src / "calib.txt")
    K2, T_c2_c0 = kitti_camera_from_P(P["P2"])
    np.testing.assert_allclose(seq.K, K2)
    gt0 = read_kitti_trajectory(src / "poses_07_kitti_with_time.txt").T_world_cam[:N]
    # camera 2 sits ~6 cm left of camera 0: its centre is c0 + R_w0 (-t_2)
    expected_centres = gt0[:, :3, 3] + gt0[:, :3, :3] @ (-T_c2_c0[:3, 3])
    np.testing.assert_allclose(seq.gt_poses[:, :3, 3], expected_centres, atol=1e-9)
    assert 0.05 < np.linalg.norm(T_c2_c0[:3, 3]) < 0.07
    # projecting a world point with cam2's GT pose and K2 equals projecting with P2 from cam0's pose
    X_w = np.array([1.0, 0.5, 12.0, 1.0])
    x_c2 = np.linalg.inv(seq.gt_poses[4]) @ X_w
    p = K2 @ x_c2[:3]
    q = P["P2"] @ (np.linalg.inv(gt0[4]) @ X_w)
    np.testing.assert_allclose(p[:2] / p[2], q[:2] / q[2], atol=1e-6)
    assert open_sequence(seq_dir, kitti_camera=0).describe()["kitti_camera"] == 0


def test_kitti_groundtruth_option_with_time_column(shared_data, tmp_path):
    seq_dir, src = make_kitti(shared_data, tmp_path)
    seq = open_sequence(seq_dir, groundtruth=str(src / "poses_07_kitti_with_time.txt"))
    assert len(seq.ground_truth) == 1101 and np.isfinite(seq.gt_poses).all()
    ref = open_sequence(seq_dir)
    np.testing.assert_allclose(seq.gt_poses, ref.gt_poses, atol=1e-5)


def test_kitti_bad_inputs(shared_data, tmp_path):
    seq_dir, _ = make_kitti(shared_data, tmp_path)
    lines = (seq_dir / "times.txt").read_text().splitlines()
    (seq_dir / "times.txt").write_text("\n".join(lines[:-1]) + "\n")
    with pytest.raises(SequenceError, match=r"times.txt: 7 timestamps for 8 images"):
        open_sequence(seq_dir)
    lines[3] = lines[1]
    (seq_dir / "times.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(SequenceError, match=r"times.txt:4: timestamp .* is not after"):
        open_sequence(seq_dir)
    with pytest.raises(SequenceError, match="kitti_camera"):
        open_sequence(seq_dir, kitti_camera=5)
    with pytest.raises(SequenceError, match=r"image_2: folder not found"):
        open_sequence(seq_dir, kitti_camera=2)
    (seq_dir / "times.txt").unlink()
    with pytest.warns(UserWarning, match="no times.txt; timestamps assume 10 Hz"):
        seq = open_sequence(seq_dir)
    np.testing.assert_allclose(seq.timestamps, np.arange(N) / 10.0)
