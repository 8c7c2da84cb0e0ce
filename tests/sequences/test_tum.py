"""TUM layout: list files, association as TUM's tools do, the real 7-Scenes and KITTI-07 excerpts,
dataset-name calibrations with undistortion, depth units, masks, and every bad-input case."""

import warnings

import cv2
import numpy as np
import pytest

from sequences import SequenceError, UnreadableFrameError, open_sequence
from sequences.intrinsics import K_from_params, TUM_FR1
from sequences.trajectory import associate_timestamps, read_tum_trajectory
from sequences.tum import read_list_file

# --- a small TUM folder built in tmp_path ------------------------------------------------------


def make_tum(root, n=6, size=(64, 48), t0=100.0, dt=1 / 30, depth=True, gt=True, seed=0, depth_offset=0.004, cam=True):
    W, H = size
    rng = np.random.default_rng(seed)
    (root / "rgb").mkdir(parents=True)
    if cam:
        (root / "cam.txt").write_text(f"{0.9 * W} 0 {W / 2 - 0.3}\n0 {0.9 * W} {H / 2 + 0.2}\n0 0 1\n")
    rgb_lines = ["# color images", "# timestamp filename"]
    depth_lines = ["# depth maps", "# timestamp filename"]
    if depth:
        (root / "depth").mkdir()
    for i in range(n):
        t = t0 + i * dt
        cv2.imwrite(str(root / f"rgb/{t:.6f}.png"), rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        if depth:
            td = t + depth_offset
            raw = rng.integers(2000, 20000, (H, W)).astype(np.uint16)
            raw[0, :5] = 0
            cv2.imwrite(str(root / f"depth/{td:.6f}.png"), raw)
            depth_lines.append(f"{td:.6f} depth/{td:.6f}.png")
    (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    if depth:
        (root / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    if gt:  # 100 Hz, moving along x at 1 m/s, rotating about y at 0.5 rad/s
        ts = np.arange(t0 - 0.05, t0 + n * dt + 0.05, 0.01)
        lines = ["# ground truth", "# timestamp tx ty tz qx qy qz qw"]
        for t in ts:
            a = 0.25 * (t - t0)
            lines.append(f"{t:.4f} {t - t0:.6f} 0 0 0 {np.sin(a):.9f} 0 {np.cos(a):.9f}")
        (root / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    return root


# --- association, as TUM's associate.py does it ------------------------------------------------


def tum_read_file_list(filename):
    """TUM's associate.read_file_list, literally (plus skipping a header line without '#', which the
    shared index files have and TUM's script would choke on)."""
    file = open(filename)
    data = file.read()
    lines = data.replace(",", " ").replace("\t", " ").split("\n")
    rows = [[v.strip() for v in line.split(" ") if v.strip() != ""] for line in lines if len(line) > 0 and line[0] != "#"]
    rows = [r for r in rows if r[0].replace(".", "", 1).isdigit()]
    rows = [(float(r[0]), r[1:]) for r in rows if len(r) > 1]
    return dict(rows)


def tum_associate(first_list, second_list, offset, max_difference):
    """TUM's associate.associate, literally: all pairs within max_difference, closest first."""
    first_keys = list(first_list.keys())
    second_keys = list(second_list.keys())
    potential_matches = [
        (abs(a - (b + offset)), a, b)
        for a in first_keys
        for b in second_keys
        if abs(a - (b + offset)) < max_difference
    ]
    potential_matches.sort()
    matches = []
    for diff, a, b in potential_matches:
        if a in first_keys and b in second_keys:
            first_keys.remove(a)
            second_keys.remove(b)
            matches.append((a, b))
    matches.sort()
    return matches


def test_fr1_xyz_association_equals_tum_associate(shared_data):
    root = shared_data / "tum_fr1_xyz_index"
    rgb, depth = read_list_file(root / "rgb.txt"), read_list_file(root / "depth.txt")
    ref_rgb, ref_depth = tum_read_file_list(root / "rgb.txt"), tum_read_file_list(root / "depth.txt")
    # parsing agrees with TUM's reader
    assert list(rgb.timestamps) == list(ref_rgb) and [ref_rgb[t][0] for t in rgb.timestamps] == rgb.files
    assert len(rgb.files) == 798 and len(depth.files) == 798
    ref = tum_associate(ref_rgb, ref_depth, 0.0, 0.02)
    ia, ib = associate_timestamps(rgb.timestamps, depth.timestamps, 0.02)
    ours = [(rgb.timestamps[i], depth.timestamps[j]) for i, j in zip(ia, ib)]
    assert ours == ref
    assert len(ref) == 792


def test_fr1_xyz_index_without_images_is_a_clear_error(shared_data):
    with pytest.raises(SequenceError, match=r"rgb/1305031102\.175304\.png: file not found.*792 of 792"):
        open_sequence(shared_data / "tum_fr1_xyz_index")


def test_list_file_header_comments_and_spaces(tmp_path):
    p = tmp_path / "rgb.txt"
    p.write_text("# comment\ntimestamp filename\n\n1.0 rgb/a b.png\n2.0\trgb/c.png\n")
    lf = read_list_file(p)
    assert lf.files == ["rgb/a b.png", "rgb/c.png"] and lf.linenos == [4, 5] and lf.comments == ["comment"]


# --- the real excerpts -------------------------------------------------------------------------


def test_7scenes_excerpt(shared_data):
    root = shared_data / "7scenes_redkitchen_0-499"
    seq = open_sequence(root)
    assert len(seq) == 500 and seq.format == "tum" and seq.has_depth and seq.size == (640, 480)
    np.testing.assert_allclose(seq.K, K_from_params(0.91 * 585, 0.91 * 585, 313, 239))
    d = seq.describe()
    assert d["depth_scale"] == 1000 and 65535 in d["depth_invalid"] and d["dataset_rule"] == "Microsoft 7-Scenes"
    assert d["depth"] == "registered" and d["registration"]["depth_K"][0][0] == 585
    gt = read_tum_trajectory(root / "groundtruth.txt")
    assert len(seq.ground_truth) == 500 and np.isfinite(seq.gt_poses).all()
    np.testing.assert_allclose(seq.gt_poses, gt.T_world_cam, atol=1e-9)  # same stamps: no interpolation
    np.testing.assert_allclose(seq.timestamps[:3], [0.0, 0.033333, 0.066667])
    raw = open_sequence(root, register_depth=False, end=3)
    f = raw[1]
    png = cv2.imread(str(root / "depth" / "0.033333.png"), cv2.IMREAD_UNCHANGED)
    expected = np.where((png == 0) | (png == 65535), 0, png / 1000.0)
    np.testing.assert_allclose(f.depth, expected, rtol=1e-6)
    assert 0.5 < np.median(f.depth[f.depth > 0]) < 4.0  # a kitchen, in metres
    np.testing.assert_allclose(f.T_world_cam, gt.T_world_cam[1])
    assert f.image.shape == (480, 640, 3) and f.image.dtype == np.uint8


def test_kitti07_excerpt_in_tum_layout(shared_data):
    root = shared_data / "kitti07_0-159"
    seq = open_sequence(root)
    assert len(seq) == 160 and seq.size == (1226, 370) and not seq.has_depth
    np.testing.assert_allclose(seq.K, K_from_params(707.0912, 707.0912, 601.8873, 183.1104))
    f = seq[5]
    assert f.image.shape == (370, 1226, 3)
    assert np.array_equal(f.image[..., 0], f.image[..., 1]) and np.array_equal(f.image[..., 1], f.image[..., 2])
    gray = cv2.imread(seq.image_path(5), cv2.IMREAD_UNCHANGED)
    assert gray.ndim == 2 and np.array_equal(f.image[..., 0], gray)
    assert np.isfinite(seq.gt_poses).all() and len(seq.ground_truth) == 1101
    np.testing.assert_allclose(seq[0].T_world_cam, np.eye(4), atol=1e-6)
    # the car starts forward (+z of camera 0), then turns: ~80 m travelled over the 16 s excerpt
    assert 0.05 < seq.gt_poses[1, 2, 3] < 0.15 and seq.gt_poses[10, 2, 3] > 1.0
    assert 60 < np.linalg.norm(np.diff(seq.gt_poses[:, :3, 3], axis=0), axis=1).sum() < 120


# --- a TUM folder built here ---------------------------------------------------------------------


def test_association_drops_frames_without_depth_and_interpolates_gt(tmp_path):
    root = make_tum(tmp_path / "seq", n=6)
    # remove one depth entry: its RGB frame has no partner within 20 ms
    lines = (root / "depth.txt").read_text().splitlines()
    (root / "depth.txt").write_text("\n".join(lines[:4] + lines[5:]) + "\n")
    seq = open_sequence(root)
    assert len(seq) == 5 and seq.describe()["associated"] == 5 and seq.describe()["depth_scale"] == 5000
    assert seq.describe()["depth_scale_source"].startswith("TUM default")
    t = seq.timestamps
    np.testing.assert_allclose(seq.gt_poses[:, 0, 3], t - 100.0, atol=1e-6)  # linear in x
    # slerp: the rotation angle about y grows linearly (0.5 rad/s)
    np.testing.assert_allclose(np.arctan2(seq.gt_poses[:, 0, 2], seq.gt_poses[:, 0, 0]), 0.5 * (t - 100), atol=1e-6)
    f = seq[0]
    raw = cv2.imread(seq.depth_path(0), cv2.IMREAD_UNCHANGED)
    np.testing.assert_allclose(f.depth, raw / 5000.0, rtol=1e-6)
    assert (f.depth[0, :5] == 0).all()
    # load_depth=False keeps every RGB frame
    assert len(open_sequence(root, load_depth=False)) == 6


def test_depth_scale_precedence(tmp_path):
    root = make_tum(tmp_path / "seq", n=3)
    assert open_sequence(root).describe()["depth_scale"] == 5000
    (root / "depth.txt").write_text("# depth in millimetres, 65535 = invalid\n" + (root / "depth.txt").read_text())
    d = open_sequence(root).describe()
    assert d["depth_scale"] == 1000 and "millimetres" in d["depth_scale_source"] and d["depth_invalid"] == [65535.0]
    (root / "sequence.yaml").write_text("depth_scale: 2000\n")
    assert open_sequence(root).describe()["depth_scale"] == 2000
    seq = open_sequence(root, depth_scale=4000)
    assert seq.describe()["depth_scale"] == 4000
    raw = cv2.imread(seq.depth_path(0), cv2.IMREAD_UNCHANGED)
    np.testing.assert_allclose(seq[0].depth, raw / 4000.0, rtol=1e-6)


def test_intrinsics_precedence(tmp_path):
    root = make_tum(tmp_path / "rgbd_dataset_freiburg3_x", n=2, size=(640, 480), depth=False, gt=False, cam=False)
    seq = open_sequence(root)
    assert seq.describe()["K_source"] == "dataset rule: TUM fr3" and not seq.describe()["undistorted"]
    (root / "cam.txt").write_text("600 0 320\n0 601 240\n0 0 1\n")
    assert open_sequence(root).K[1, 1] == 601
    (root / "sequence.yaml").write_text("K: [610, 611, 320, 240]\n")
    assert open_sequence(root).K[1, 1] == 611
    assert open_sequence(root, K=[620, 621, 320, 240]).K[1, 1] == 621


def test_unknown_camera_is_guessed_and_announced(tmp_path):
    root = make_tum(tmp_path / "seq", n=2, depth=False, gt=False, cam=False)
    with pytest.warns(UserWarning, match="guessing a 60 deg"):
        seq = open_sequence(root)
    assert seq.describe()["guesses"] and seq.describe()["K_source"].startswith("guess")
    with pytest.warns(UserWarning, match="guessing a 90 deg"):
        seq = open_sequence(root, fov_deg=90)
    assert seq.K[0, 0] == pytest.approx(32.0)


def test_fr1_images_are_undistorted_with_the_calibration(tmp_path):
    W, H = 640, 480
    root = make_tum(tmp_path / "rgbd_dataset_freiburg1_dots", n=1, size=(W, H), gt=False, cam=False)
    K, dist = TUM_FR1.K, TUM_FR1.distortion
    # dots at known undistorted positions, drawn where the distorted camera sees them
    targets = np.array([[60.3, 50.2], [320.0, 240.0], [580.7, 420.4], [100.2, 400.6], [500.5, 80.8]])
    rays = np.hstack([np.linalg.solve(K, np.vstack([targets.T, np.ones(len(targets))]))[:2].T, np.ones((len(targets), 1))])
    distorted, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, dist)
    distorted = distorted.reshape(-1, 2)
    v, u = np.mgrid[0:H, 0:W]
    img = np.zeros((H, W), np.float64)
    for du, dv in distorted:
        img += 250 * np.exp(-((u - du) ** 2 + (v - dv) ** 2) / (2 * 1.5**2))
    rgb_path = root / (root / "rgb.txt").read_text().splitlines()[-1].split()[1]
    cv2.imwrite(str(rgb_path), np.repeat(np.clip(img, 0, 255).astype(np.uint8)[..., None], 3, 2))
    depth_path = root / (root / "depth.txt").read_text().splitlines()[-1].split()[1]
    # two depths in 8x8 blocks: any interpolation across a block edge would create other values
    raw = np.where(((u // 8 + v // 8) % 2) == 0, 4000, 12000).astype(np.uint16)
    cv2.imwrite(str(depth_path), raw)
    seq = open_sequence(root)
    assert seq.describe()["undistorted"] and seq.describe()["dataset_rule"] == "TUM fr1"
    np.testing.assert_allclose(seq.K, K)  # K is kept as the new camera matrix
    f = seq[0]
    out = f.image[..., 0].astype(np.float64)
    for (tu, tv), (du, dv) in zip(targets, distorted):
        assert np.hypot(tu - du, tv - dv) > 1.0 or (tu, tv) == (320.0, 240.0)
        win = (slice(int(tv) - 6, int(tv) + 7), slice(int(tu) - 6, int(tu) + 7))
        w = out[win]
        cu = (w * u[win]).sum() / w.sum()
        cv = (w * v[win]).sum() / w.sum()
        assert np.hypot(cu - tu, cv - tv) < 0.2, ((tu, tv), (cu, cv))
    # same as OpenCV's own undistort; depth uses nearest (values are never blended)
    ref = cv2.undistort(cv2.cvtColor(cv2.imread(str(rgb_path)), cv2.COLOR_BGR2RGB), K, dist)
    assert np.abs(f.image.astype(int) - ref.astype(int)).max() <= 1
    assert set(np.unique(f.depth).tolist()) == {0.0, np.float32(0.8).item(), np.float32(2.4).item()}
    assert (f.depth == 0).any()  # borders outside the distorted image are invalid, not smeared


def test_masks_are_associated_and_resized(tmp_path):
    root = make_tum(tmp_path / "seq", n=4, size=(64, 48), gt=False)
    (root / "mask").mkdir()
    lines = []
    for line in (root / "rgb.txt").read_text().splitlines()[2:]:
        t = line.split()[0]
        m = np.zeros((48, 64), np.uint8)
        m[10:30, 20:40] = 255
        cv2.imwrite(str(root / f"mask/{t}.png"), m)
        lines.append(f"{t} mask/{t}.png")
    (root / "mask.txt").write_text("# masks\n" + "\n".join(lines[:3]) + "\n")  # last frame has none
    (root / "sequence.yaml").write_text("depth_scale: 5000\nmasks: mask.txt\nK: [50, 50, 31.5, 23.5]\nsynthetic: true\n")
    seq = open_sequence(root, size=(32, 24))
    assert seq.has_masks and seq.describe()["frames_with_mask"] == 3
    f = seq[0]
    assert f.mask.dtype == bool and f.mask.shape == (24, 32) and f.depth.shape == (24, 32)
    assert f.mask.sum() == 10 * 10 and f.mask[5:15, 10:20].all()
    assert seq[3].mask is None


# --- bad input: one clear message each ---------------------------------------------------------


def test_missing_rgb_txt(tmp_path):
    root = make_tum(tmp_path / "seq", n=2)
    (root / "rgb.txt").unlink()
    (root / "sequence.yaml").write_text("format: tum\n")
    with pytest.raises(SequenceError, match=r"seq/rgb.txt: file not found"):
        open_sequence(root)


def test_malformed_line_names_file_and_line(tmp_path):
    root = make_tum(tmp_path / "seq", n=4)
    lines = (root / "rgb.txt").read_text().splitlines()
    lines[4] = "100.0667abc rgb/x.png"
    (root / "rgb.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(SequenceError, match=r"rgb.txt:5: expected 'timestamp path'"):
        open_sequence(root)
    lines[4] = "100.0667"
    (root / "rgb.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(SequenceError, match=r"rgb.txt:5: expected 'timestamp path', got only"):
        open_sequence(root)


def test_non_increasing_timestamps(tmp_path):
    root = make_tum(tmp_path / "seq", n=4)
    lines = (root / "depth.txt").read_text().splitlines()
    lines[3], lines[4] = lines[4], lines[3]
    (root / "depth.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(SequenceError, match=r"depth.txt:5: timestamp .* is not after the previous one"):
        open_sequence(root)


def test_images_listed_but_absent(tmp_path):
    root = make_tum(tmp_path / "seq", n=5)
    seq_paths = sorted((root / "rgb").iterdir())
    seq_paths[2].unlink()
    with pytest.raises(SequenceError, match=rf"{seq_paths[2].name}: file not found.*skip_unreadable"):
        open_sequence(root)
    with pytest.warns(UserWarning, match="skipped 1 unreadable"):
        seq = open_sequence(root, skip_unreadable=True)
    assert len(seq) == 4 and seq.skipped == [(str(seq_paths[2]), "file not found")]
    assert seq.describe()["skipped"] == [[str(seq_paths[2]), "file not found"]]


def test_empty_sequence(tmp_path):
    root = tmp_path / "seq"
    root.mkdir()
    (root / "rgb.txt").write_text("# color images\n# timestamp filename\n")
    with pytest.raises(SequenceError, match=r"rgb.txt: lists no images \(an empty sequence\)"):
        open_sequence(root)


def test_ground_truth_that_does_not_overlap(tmp_path):
    root = make_tum(tmp_path / "seq", n=3, gt=False)
    (root / "groundtruth.txt").write_text("500.0 0 0 0 0 0 0 1\n500.1 0 0 0 0 0 0 1\n")
    with pytest.raises(SequenceError, match=r"groundtruth.txt: ground truth \(t = 500.000 .. 500.100 s.*does not overlap the frames \(t = 100.000"):
        open_sequence(root)


def test_ground_truth_gaps_are_not_interpolated(tmp_path):
    root = make_tum(tmp_path / "seq", n=6, dt=0.1, gt=False, depth=False)
    # GT at 100 Hz but with a hole from 100.15 to 100.45
    ts = [t for t in np.arange(99.9, 100.7, 0.01) if not 100.15 < t < 100.45]
    (root / "groundtruth.txt").write_text("".join(f"{t:.4f} {t:.4f} 0 0 0 0 0 1\n" for t in ts))
    seq = open_sequence(root)
    ok = np.isfinite(seq.gt_poses[:, 0, 0])
    np.testing.assert_array_equal(ok, [True, True, False, False, False, True])
    assert seq[2].T_world_cam is None and seq[1].T_world_cam is not None


def test_corrupt_image(tmp_path):
    root = make_tum(tmp_path / "seq", n=4)
    bad = sorted((root / "rgb").iterdir())[2]
    bad.write_bytes(b"this is not a png")
    seq = open_sequence(root)  # found only when decoded
    with pytest.raises(UnreadableFrameError, match=rf"{bad.name}: cannot decode image"):
        seq[2]
    with pytest.raises(SequenceError, match="cannot decode"):
        list(seq)
    seq = open_sequence(root, skip_unreadable=True)
    with pytest.warns(UserWarning, match="skipping unreadable frame"):
        frames = list(seq)
    assert [f.index for f in frames] == [0, 1, 3] and seq.skipped[0][0] == str(bad)
    # a corrupt *first* frame is found at open
    first = sorted((root / "rgb").iterdir())[0]
    first.write_bytes(b"\x89PNG garbage")
    with pytest.raises(SequenceError, match=rf"{first.name}: cannot decode"):
        open_sequence(root)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert len(open_sequence(root, skip_unreadable=True)) == 3


def test_depth_size_mismatch_needs_depth_K(tmp_path):
    root = make_tum(tmp_path / "seq", n=2, gt=False)
    for p in (root / "depth").iterdir():
        cv2.imwrite(str(p), np.full((24, 32), 5000, np.uint16))
    with pytest.raises(SequenceError, match=r"depth images are 32x24 but RGB images are 64x48.*depth_K"):
        open_sequence(root)
    (root / "sequence.yaml").write_text("depth_K: [25, 25, 15.75, 11.75]\n")
    seq = open_sequence(root)  # a half-resolution depth camera: registered into RGB
    assert seq.describe()["depth"] == "registered"
    d = seq[0].depth
    # magnification 2: each depth pixel covers 2x2 RGB pixels, so the map is dense (no hole pattern)
    assert d.shape == (48, 64) and np.allclose(d[d > 0], 1.0) and (d[1:-1, 1:-1] > 0).all()
