"""Videos: the real DAVIS mp4 against its image folder; exact counts, seeking, fallback, pickling."""

import pickle
import warnings

import cv2
import numpy as np
import pytest

from sequences import SequenceError, open_sequence


@pytest.fixture(scope="module")
def davis(shared_data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # intrinsics/fps guesses
        video = open_sequence(shared_data / "davis_lady_running" / "lady-running.mp4")
        folder = open_sequence(shared_data / "davis_lady_running" / "lady-running")
    return video, folder


def test_video_and_folder_agree(davis):
    video, folder = davis
    assert video.format == "video" and len(video) == len(folder) == 65
    assert video.size == folder.size == (854, 480)
    np.testing.assert_allclose(video.timestamps, np.arange(65) / 30.0)
    d = video.describe()
    assert d["native_fps"] == 30.0 and d["frame_count_source"] == "container frame count (verified)"
    assert d["random_access"] == "seek (verified)"
    diffs, neighbour = [], []
    prev = None
    for fv, ff in zip(video, folder):
        a, b = fv.image.astype(np.float32), ff.image.astype(np.float32)
        diffs.append(np.abs(a - b).mean())
        if prev is not None:
            neighbour.append(np.abs(a - prev).mean())
        prev = b
    diffs, neighbour = np.array(diffs), np.array(neighbour)
    assert len(diffs) == 65
    assert diffs.max() < 5.0  # H.264 vs JPEG: ~3 grey levels
    # and it is the *same* frame: the neighbouring frame is clearly further away
    assert np.median(neighbour) > 2 * np.median(diffs)


def test_random_access_equals_sequential(davis):
    video, _ = davis
    sequential = [f.image for f in video[:50]]
    for i in [40, 3, 49, 10, 11, 0, 45]:  # backwards, forwards, far and near jumps
        np.testing.assert_array_equal(video[i].image, sequential[i])
    np.testing.assert_array_equal(video[-1].image, video[64].image)


def test_sequential_fallback_gives_the_same_frames(davis, shared_data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        seq = open_sequence(shared_data / "davis_lady_running" / "lady-running.mp4")
    frames = seq._core.index.images
    frames.seekable = False  # as if seeking had been found inexact
    for i in [30, 5, 6, 64, 2]:
        np.testing.assert_array_equal(seq[i].image, davis[0][i].image)


def test_pickled_sequence_reopens_the_video(davis):
    video, _ = davis
    clone = pickle.loads(pickle.dumps(video))
    np.testing.assert_array_equal(clone[12].image, video[12].image)


def _write_avi(path, n, size=(48, 32), fps=12.0):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    assert writer.isOpened()
    for i in range(n):
        img = np.zeros((size[1], size[0], 3), np.uint8)
        img[:, :, 1] = 5 * i  # the frame number, readable after lossy coding
        writer.write(img)
    writer.release()


def test_written_video_frame_order_fps_and_resize(tmp_path):
    path = tmp_path / "clip.avi"
    _write_avi(path, 17)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        seq = open_sequence(path, size=(24, 16))
    assert len(seq) == 17 and seq.size == (24, 16)
    np.testing.assert_allclose(seq.timestamps, np.arange(17) / 12.0)
    for i in [0, 16, 7, 8, 3]:
        assert abs(float(seq[i].image[..., 1].mean()) - 5 * i) < 2.0
    assert seq.frame_id(7) == "frame000007" and seq.image_path(7).endswith("clip.avi#7")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert open_sequence(path, fps=24).timestamps[-1] == pytest.approx(16 / 24)


def test_bad_video_files(tmp_path):
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"\x00" * 1000)
    with pytest.raises(SequenceError, match=r"broken.mp4: (cannot open the video|the video has no decodable frames)"):
        open_sequence(bad)
    with pytest.raises(SequenceError, match=r"missing.mp4: no such file"):
        open_sequence(tmp_path / "missing.mp4")


def test_video_groundtruth_option(tmp_path):
    path = tmp_path / "clip.avi"
    _write_avi(path, 6, fps=10.0)
    gt = tmp_path / "gt.txt"
    gt.write_text("".join(f"{t:.2f} {t:.2f} 0 0 0 0 0 1\n" for t in np.arange(0, 0.55, 0.05)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        seq = open_sequence(path, groundtruth=str(gt))
    np.testing.assert_allclose(seq.gt_poses[:, 0, 3], np.arange(6) / 10, atol=1e-9)
