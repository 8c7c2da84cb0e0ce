"""Image folders: the real DAVIS clip, natural order, intrinsics and timestamp sources."""

import cv2
import numpy as np
import pytest

from sequences import GuessWarning, SequenceError, open_sequence
from sequences.intrinsics import fov_K


def test_davis_folder(shared_data):
    root = shared_data / "davis_lady_running" / "lady-running"
    with pytest.warns(GuessWarning) as record:
        seq = open_sequence(root)
    messages = " | ".join(str(w.message) for w in record)
    assert "60 deg horizontal field of view" in messages and "30 Hz" in messages
    assert seq.format == "folder" and len(seq) == 65 and seq.size == (854, 480) and not seq.has_depth
    assert seq.ground_truth is None and np.isnan(seq.gt_poses).all() and seq[0].T_world_cam is None
    np.testing.assert_allclose(seq.K, fov_K(854, 480, 60.0))
    d = seq.describe()
    assert len(d["guesses"]) == 2 and d["K_source"].startswith("guess")
    np.testing.assert_allclose(seq.timestamps, np.arange(65) / 30.0)
    assert seq.frame_id(7) == "00007" and seq.image_path(7).endswith("00007.jpg")
    f = seq[64]
    ref = cv2.cvtColor(cv2.imread(str(root / "00064.jpg")), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(f.image, ref)


def _write_images(folder, names, size=(40, 30)):
    folder.mkdir(parents=True, exist_ok=True)
    for i, name in enumerate(names):
        img = np.full((size[1], size[0], 3), 10 * i, np.uint8)
        cv2.imwrite(str(folder / name), img)


def test_natural_order_cam_txt_and_times(tmp_path):
    root = tmp_path / "clip"
    _write_images(root, ["frame1.png", "frame2.png", "frame10.png", "frame9.jpg"])
    (root / "notes.txt").write_text("not an image\n")
    (root / "cam.txt").write_text("45 0 19.5\n0 44 14.5\n0 0 1\n")
    (root / "times.txt").write_text("0.0\n0.5\n1.0\n1.5\n")
    seq = open_sequence(root)
    assert [seq.frame_id(i) for i in range(4)] == ["frame1", "frame2", "frame9", "frame10"]
    assert seq.K[1, 1] == 44 and seq.describe()["K_source"] == "cam.txt" and seq.describe()["guesses"] == []
    np.testing.assert_allclose(seq.timestamps, [0, 0.5, 1.0, 1.5])
    assert seq[2].image[0, 0, 0] == 30  # frame9.jpg was written 4th (value 30)
    # an explicit fps wins over times.txt; K option over cam.txt
    seq = open_sequence(root, fps=4, K=[50, 50, 19.5, 14.5])
    np.testing.assert_allclose(seq.timestamps, [0, 0.25, 0.5, 0.75])
    assert seq.K[0, 0] == 50 and seq.describe()["K_source"] == "option K"


def test_folder_with_groundtruth_and_descriptor(tmp_path):
    root = tmp_path / "clip"
    _write_images(root / "images", [f"{i:03d}.png" for i in range(5)])
    (root / "sequence.yaml").write_text("format: folder\nrgb: images\nfps: 10\nK: [40, 40, 19.5, 14.5]\ngroundtruth: gt.txt\n")
    (root / "gt.txt").write_text("".join(f"{t:.2f} {t:.2f} 0 0 0 0 0 1\n" for t in np.arange(0, 0.45, 0.05)))
    seq = open_sequence(root)
    np.testing.assert_allclose(seq.timestamps, np.arange(5) / 10)
    np.testing.assert_allclose(seq.gt_poses[:, 0, 3], np.arange(5) / 10, atol=1e-9)


def test_folder_errors(tmp_path):
    root = tmp_path / "clip"
    root.mkdir()
    (root / "readme.txt").write_text("nothing here\n")
    with pytest.raises(SequenceError, match="unknown sequence format"):
        open_sequence(root)
    with pytest.raises(SequenceError, match=r"no images .* \(an empty sequence\)"):
        open_sequence(root, format="folder")
    _write_images(root, ["a.png", "b.png"])
    (root / "times.txt").write_text("0\n1\n2\n")
    with pytest.raises(SequenceError, match=r"times.txt: 3 timestamps for 2 frames"):
        open_sequence(root)
    (root / "times.txt").unlink()
    _write_images(root, ["c.png"], size=(20, 20))
    with pytest.warns(GuessWarning):
        seq = open_sequence(root)
    with pytest.raises(SequenceError, match=r"c.png: image is 20x20, the sequence's first frame is 40x30"):
        seq[2]
