"""Static-camera filter: real duplicated frames are caught, float arithmetic avoids the uint8
wrap-around bug, a known shift is measured in training pixels, boundaries are respected."""

import cv2
import numpy as np
import pytest

from training.data.motion import analysis_size, moving_targets, pair_motion, sequence_motion, to_grey


@pytest.fixture(scope="module")
def kitchen(shared_data):
    from sequences import open_sequence

    # frames 220..239 of the 7-Scenes excerpt: frames 227 and 228 are byte-identical (a repeated frame)
    seq = open_sequence(shared_data / "7scenes_redkitchen_0-499", start=220, end=240, load_depth=False)
    return np.stack([seq[i].image for i in range(len(seq))])


def test_uint8_wraparound_would_keep_a_static_pair(kitchen):
    a = kitchen[0]
    noise = np.random.default_rng(0).integers(-2, 3, a.shape)
    b = np.clip(a.astype(np.int16) + noise, 0, 255).astype(np.uint8)  # same view, sensor noise only
    size = analysis_size((a.shape[1], a.shape[0]), 160)
    ga, gb = to_grey(a, size), to_grey(b, size)
    naive = float(np.abs(ga - gb).mean())  # the bug: uint8 subtraction wraps 1 - 2 to 255
    ours = pair_motion(ga, gb, "intensity")
    threshold = 3.0
    assert naive > 5 * threshold  # naive: "lots of motion", the static pair is kept
    assert ours < 1.0 < threshold  # float: the static pair is dropped
    moving = pair_motion(to_grey(kitchen[0], size), to_grey(kitchen[5], size), "intensity")
    assert moving > threshold
    # the flow measure agrees: noise is not motion
    assert pair_motion(ga, gb, "flow", (2.0, 2.0)) < 0.1


def test_real_repeated_frame_is_dropped(kitchen):
    np.testing.assert_array_equal(kitchen[7], kitchen[8])  # the data's quirk this test relies on
    for measure, threshold in (("flow", 0.25), ("intensity", 1.0)):
        motion = sequence_motion(kitchen, 1, measure, 160, (320, 256))
        assert motion.shape == (len(kitchen) - 1,)
        assert motion[7] < 1e-3  # the identical pair
        others = np.delete(motion, 7)
        assert np.median(others) > 4 * threshold
        keep = moving_targets(motion, len(kitchen), 1, threshold)
        assert not keep[7] and not keep[8]  # both snippets that use the repeated pair
        assert not keep[0] and not keep[-1]  # no reference outside the sequence
        assert keep[2:7].all()


def test_known_shift_is_measured_in_training_pixels(kitchen):
    a = kitchen[0]
    h, w = a.shape[:2]
    shift = 12.0  # pixels at 640x480
    b = cv2.warpAffine(a, np.array([[1.0, 0, shift], [0, 1.0, 0]]), (w, h), borderMode=cv2.BORDER_REFLECT)
    motion = sequence_motion(np.stack([a, b]), 1, "flow", 160, (320, 256))
    assert motion[0] == pytest.approx(shift * 320 / w, rel=0.1)  # 6 px at the training width
    motion_small = sequence_motion(np.stack([a, b]), 1, "flow", 160, (96, 64))
    assert motion_small[0] == pytest.approx(shift * 96 / w, rel=0.1)


def test_handheld_video_moves(shared_data):
    from sequences import open_sequence

    with pytest.warns(Warning):  # no intrinsics/fps in the DAVIS folder: the reader announces guesses
        seq = open_sequence(shared_data / "davis_lady_running" / "lady-running", end=12)
    frames = np.stack([seq[i].image for i in range(len(seq))])
    motion = sequence_motion(frames, 1, "flow", 160, (320, 256))
    assert (motion > 1.0).all()  # the camera moves in every pair


def test_moving_targets_uses_both_pairs_and_skip():
    motion = np.array([1.0, 1.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0])  # pairs (i, i + 2) for 10 frames, skip 2
    keep = moving_targets(motion, 10, 2, 0.5)
    # targets 2..7 have references inside; pair 2 = (2, 4) is static: targets 2 (t, t+k) and 4 (t-k, t)
    np.testing.assert_array_equal(np.flatnonzero(keep), [3, 5, 6, 7])
    assert not moving_targets(np.zeros(0), 2, 1, 0.0).any()
    with pytest.raises(ValueError, match="pairs"):
        moving_targets(np.ones(3), 10, 2, 0.5)


def test_unknown_measure():
    g = np.zeros((8, 8), np.uint8)
    with pytest.raises(ValueError, match="measure"):
        pair_motion(g, g, "sift")


def _shifted_frames(step_px: float, n: int = 30, size=(160, 128)) -> list[np.ndarray]:
    """A textured image panning ``step_px`` pixels per frame (at ``size``), rendered by warping."""
    rng = np.random.default_rng(1)
    base = cv2.GaussianBlur(rng.integers(0, 256, (size[1] + 40, size[0] + 400, 3)).astype(np.uint8), (5, 5), 1.5)
    frames = []
    for i in range(n):
        M = np.float32([[1, 0, -step_px * i - 20], [0, 1, -20]])
        frames.append(cv2.warpAffine(base, M, size, flags=cv2.INTER_LINEAR))
    return frames


@pytest.mark.parametrize("step, expected", [(0.5, 6), (1.0, 3), (3.5, 1), (0.1, 8)])
def test_frame_skip_for_motion_reaches_the_target_parallax(step, expected):
    from training.data.motion import frame_skip_for_motion

    k, med = frame_skip_for_motion(_shifted_frames(step, n=40), (160, 128), target_px=3.0, max_skip=8)
    assert med == pytest.approx(step, rel=0.25, abs=0.05)
    assert k == min(8, max(1, int(np.ceil(3.0 / med))))  # the smallest skip reaching 3 px, within 1 .. 8
    assert abs(k - expected) <= 1  # expected: ceil(3 / true step)


def test_frame_skip_for_motion_keeps_half_the_frames_as_targets():
    from training.data.motion import frame_skip_for_motion

    k, _ = frame_skip_for_motion(_shifted_frames(0.2, n=13), (160, 128), target_px=3.0, max_skip=8)
    assert k == 3  # (13 - 1) // 4: t - k .. t + k leaves at least half of 13 frames as targets
    assert frame_skip_for_motion(_shifted_frames(1.0, n=2), (160, 128), 3.0, 8)[0] == 1
