"""Sequence behaviour common to all formats: laziness, unreadable frames, pickling, reading files."""

import pickle
import warnings

import cv2
import numpy as np
import pytest

from sequences import SequenceError, UnreadableFrameError, open_sequence
from sequences.base import read_depth, read_rgb


def _folder(tmp_path, n=5, size=(32, 24)):
    root = tmp_path / "seq"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rgb, dep = [], []
    for i in range(n):
        t = f"{i / 10:.6f}"
        cv2.imwrite(str(root / f"rgb/{t}.png"), np.full((size[1], size[0], 3), 20 * i, np.uint8))
        cv2.imwrite(str(root / f"depth/{t}.png"), np.full((size[1], size[0]), 1000 * (i + 1), np.uint16))
        rgb.append(f"{t} rgb/{t}.png")
        dep.append(f"{t} depth/{t}.png")
    (root / "rgb.txt").write_text("\n".join(rgb) + "\n")
    (root / "depth.txt").write_text("\n".join(dep) + "\n")
    (root / "cam.txt").write_text("30 0 15.5\n0 30 11.5\n0 0 1\n")
    return root


def test_frames_are_read_lazily(tmp_path, monkeypatch):
    root = _folder(tmp_path)
    calls = []
    import sequences.base as base

    real = base.read_rgb
    monkeypatch.setattr(base, "read_rgb", lambda p: calls.append(p) or real(p))
    seq = open_sequence(root)
    n_open = len(calls)
    assert n_open == 1  # only the first frame, for its size
    f = seq[3]
    assert len(calls) == n_open + 1 and f.depth[0, 0] == pytest.approx(4000 / 5000) and f.image[0, 0, 0] == 60
    assert f.timestamp == pytest.approx(0.3) and f.path.endswith("0.300000.png") and f.size == (32, 24)


def test_corrupt_depth_is_an_unreadable_frame(tmp_path):
    root = _folder(tmp_path)
    bad = root / "depth" / "0.200000.png"
    bad.write_bytes(b"garbage")
    seq = open_sequence(root)
    with pytest.raises(UnreadableFrameError, match=r"0.200000.png: cannot decode depth image"):
        seq[2]
    seq = open_sequence(root, skip_unreadable=True)
    with pytest.warns(UserWarning, match="skipping unreadable frame"):
        assert len(list(seq)) == 4
    assert seq.skipped == [(str(bad), "cannot decode depth image (corrupt or not an image)")]
    with pytest.raises(UnreadableFrameError):  # an index cannot silently return another frame
        seq[2]
    assert len(seq.skipped) == 1  # reported once


def test_empty_and_missing_files_are_dropped_at_open(tmp_path):
    root = _folder(tmp_path)
    (root / "rgb" / "0.100000.png").write_bytes(b"")
    (root / "depth" / "0.300000.png").unlink()
    with pytest.raises(SequenceError, match=r"0.100000.png: empty file.*2 of 5 frames"):
        open_sequence(root)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        seq = open_sequence(root, skip_unreadable=True)
    assert len(seq) == 3 and [r for _, r in seq.skipped] == ["empty file", "file not found"]
    np.testing.assert_allclose(seq.timestamps, [0.0, 0.2, 0.4])
    for p in (root / "rgb").iterdir():
        p.unlink()
    with pytest.raises(SequenceError, match=r"none of the 5 frames is readable"):
        open_sequence(root, skip_unreadable=True)


def test_sequences_pickle_for_dataloader_workers(tmp_path):
    seq = open_sequence(_folder(tmp_path), size=(16, 12))
    clone = pickle.loads(pickle.dumps(seq[1:4]))
    assert len(clone) == 3
    np.testing.assert_array_equal(clone[0].image, seq[1].image)
    np.testing.assert_array_equal(clone.K, seq.K)


def test_read_helpers(tmp_path):
    gray = tmp_path / "g.png"
    cv2.imwrite(str(gray), np.arange(12, dtype=np.uint8).reshape(3, 4))
    rgb = read_rgb(str(gray))
    assert rgb.shape == (3, 4, 3) and (rgb[..., 0] == rgb[..., 2]).all()
    bgr = tmp_path / "c.png"
    img = np.zeros((2, 2, 3), np.uint8)
    img[..., 0] = 255  # blue in OpenCV's BGR
    cv2.imwrite(str(bgr), img)
    assert tuple(read_rgb(str(bgr))[0, 0]) == (0, 0, 255)
    d = tmp_path / "d.png"
    cv2.imwrite(str(d), np.array([[0, 1000, 65535]], np.uint16))
    np.testing.assert_allclose(read_depth(str(d), 1000.0, (65535,)), [[0, 1.0, 0]])
    npy = tmp_path / "d.npy"
    np.save(npy, np.array([[np.nan, 2.5, -1]], np.float32))
    np.testing.assert_allclose(read_depth(str(npy), 1.0), [[0, 2.5, 0]])
    cv2.imwrite(str(tmp_path / "rgbdepth.png"), np.zeros((2, 2, 3), np.uint8))
    with pytest.raises(UnreadableFrameError, match="single-channel"):
        read_depth(str(tmp_path / "rgbdepth.png"), 1000.0)


def test_prefetch_yields_the_same_frames_in_order(tmp_path):
    root = _folder(tmp_path, n=7)
    seq = open_sequence(root)
    plain = [f.image[0, 0, 0] for f in seq]
    assert [f.image[0, 0, 0] for f in seq.prefetch(threads=2, ahead=3)] == plain
    (root / "rgb" / "0.400000.png").write_bytes(b"broken")
    with pytest.raises(UnreadableFrameError, match="0.400000.png"):
        list(seq.prefetch())
    seq = open_sequence(root, skip_unreadable=True)
    with pytest.warns(UserWarning, match="skipping unreadable"):
        assert [f.index for f in seq.prefetch()] == [0, 1, 2, 3, 5, 6]
