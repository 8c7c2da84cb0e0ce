"""Keyframe decisions and the bounded keyframe store."""

import numpy as np
import pytest

from vo.config import KeyframeConfig
from vo.keyframes import Keyframe, KeyframeStore, keyframe_reason, median_valid_depth, pack_mask
from se3_helpers import se3_deg as se3


CFG = KeyframeConfig(max_translation_ratio=0.1, max_rotation_deg=10, min_valid_ratio=0.5, min_inlier_ratio=0.6,
                     max_frames=30, min_frames=2)


def test_no_keyframe_for_small_motion():
    assert keyframe_reason(se3((1, 2, 0), (0.05, 0, 0)), 0.9, 0.9, 5, 2.0, CFG) is None


@pytest.mark.parametrize(
    "T, valid, inlier, frames, expected",
    [
        (se3(t=(0.0, 0.0, 0.21)), 0.9, 0.9, 5, "translation"),  # 0.21 > 0.1 x median 2 m
        (se3((0, 11, 0)), 0.9, 0.9, 5, "rotation"),
        (se3(), 0.4, 0.9, 5, "overlap"),
        (se3(), 0.9, 0.5, 5, "inliers"),
        (se3(), 0.9, 0.9, 30, "max_frames"),
    ],
)
def test_each_criterion(T, valid, inlier, frames, expected):
    assert keyframe_reason(T, valid, inlier, frames, 2.0, CFG) == expected


def test_translation_is_relative_to_median_depth():
    T = se3(t=(0.15, 0, 0))
    assert keyframe_reason(T, 0.9, 0.9, 5, 1.0, CFG) == "translation"  # 0.15 > 0.1 x 1
    assert keyframe_reason(T, 0.9, 0.9, 5, 2.0, CFG) is None  # 0.15 < 0.1 x 2 (same ratio in any units)


def test_min_frames_blocks_every_criterion():
    assert keyframe_reason(se3((0, 40, 0), (1, 1, 1)), 0.1, 0.1, 1, 1.0, CFG) is None


def test_missing_ratios_are_not_judged():
    # pose mode posenet: no alignment, only motion and frame count decide
    assert keyframe_reason(se3(), None, None, 5, 1.0, CFG) is None


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="min_frames"):
        KeyframeConfig(min_frames=0)


def test_median_valid_depth_ignores_invalid():
    d = np.array([[0.0, 1.0, 2.0], [np.nan, 3.0, 0.0]], np.float32)
    assert median_valid_depth(d) == 2.0
    assert median_valid_depth(np.zeros((2, 2))) == 1.0


def test_mask_roundtrip():
    rng = np.random.default_rng(0)
    m = rng.random((13, 17)) > 0.7
    rec = Keyframe(0, 0, 0.0, 1.0, "first", pack_mask(m), m.shape)
    assert np.array_equal(rec.mask(), m)
    assert pack_mask(np.zeros((4, 4), bool)) is None  # nothing to leave out: nothing stored


class FakeSequence:
    """Frames whose image encodes the index; counts reads."""

    def __init__(self, n=10):
        self.n, self.reads = n, []

    def __getitem__(self, i):
        from sequences.frame import Frame

        self.reads.append(i)
        img = np.full((4, 5, 3), i, np.uint8)
        return Frame(i, float(i), img, np.eye(3), depth=np.full((4, 5), 1.0 + i, np.float32))


def _add(store, kf_id, frame):
    img = np.full((4, 5, 3), frame, np.uint8)
    depth = np.full((4, 5), 1.0 + frame, np.float32)
    store.add(Keyframe(kf_id, frame, float(frame), 1.0 + frame, "x", None, (4, 5)), img, depth, aligner=f"al{kf_id}")


def test_store_keeps_only_recent_in_full_and_rereads_the_rest():
    seq = FakeSequence()
    store = KeyframeStore(seq, keep_recent=2, keep_depth=False)
    for k, frame in enumerate((0, 3, 6, 9)):
        _add(store, k, frame)
    assert len(store) == 4 and store.last.kf_id == 3
    assert [d.record.kf_id for d in store.recent(5)] == [3, 2]  # newest first, bounded
    assert [d.record.kf_id for d in store.recent(5, exclude=3)] == [2]
    assert store.full(0) is None and store.full(3).aligner == "al3"
    img, depth = store.load(3)  # in memory: no read
    assert seq.reads == [] and img[0, 0, 0] == 9
    img, depth = store.load(1)  # re-read from the sequence (frame 3)
    assert seq.reads == [3] and img[0, 0, 0] == 3 and depth[0, 0] == 4.0
    with pytest.raises(ValueError, match="already stored"):
        _add(store, 1, 5)


def test_store_keeps_network_depth_as_float16():
    seq = FakeSequence()
    store = KeyframeStore(seq, keep_recent=1, keep_depth=True)
    _add(store, 0, 2)
    _add(store, 1, 4)
    assert store.records[0].depth_f16.dtype == np.float16
    _, depth = store.load(0)  # the stored network depth, not the sequence's
    assert depth.dtype == np.float32 and np.allclose(depth, 3.0)
