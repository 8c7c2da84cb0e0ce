"""The decode-once frame cache: built once and reused (nothing decoded the second time), resumable
after an interruption, exact K for stretch and crop, maps carried between views through their K."""

import cv2
import numpy as np
import pytest

from depth.geometry import scale_intrinsics
from training.data import DataConfig, SequenceSpec, build_datasets, build_frame_cache
from training.data.frame_cache import crop_box, map_between, resize_intrinsics


class CountingSequence:
    """Delegates to a real Sequence and counts decoded frames; optionally fails after ``fail_after``."""

    def __init__(self, seq, fail_after=None):
        self._seq, self.decoded, self.fail_after = seq, 0, fail_after

    def __getattr__(self, name):
        return getattr(self._seq, name)

    def __len__(self):
        return len(self._seq)

    def __getitem__(self, i):
        if self.fail_after is not None and self.decoded >= self.fail_after:
            raise KeyboardInterrupt("simulated interruption")
        self.decoded += 1
        return self._seq[i]


def _opener(record):
    from sequences import open_sequence

    def open_fn(spec):
        seq = CountingSequence(open_sequence(spec.path, **spec.options))
        record.append(seq)
        return seq

    return open_fn


@pytest.fixture(scope="module")
def kitchen_path(shared_data):
    return str(shared_data / "7scenes_redkitchen_0-499")


def _cfg(path, tmp, **kw):
    base = dict(sequences=[SequenceSpec(path, {"start": 220, "end": 250})], width=96, height=64,
                cache_dir=str(tmp), load_depth_gt=False)
    base.update(kw)
    return DataConfig(**base)


def test_cache_is_built_once(tmp_path, kitchen_path):
    cfg = _cfg(kitchen_path, tmp_path)
    opened = []
    first = build_datasets(cfg, progress=False, open_fn=_opener(opened))
    assert opened[0].decoded == 30  # every frame decoded exactly once
    cache = first.sequences[0]
    assert cache.images().shape == (30, 74, 111, 3)  # ceil(96 x 1.15), ceil(64 x 1.15)
    stamp = (cache.directory / "images.npy").stat().st_mtime_ns
    second = build_datasets(cfg, progress=False, open_fn=_opener(opened))
    assert opened[1].decoded == 0  # nothing decoded: the cache was reused
    assert second.sequences[0].directory == cache.directory
    assert (cache.directory / "images.npy").stat().st_mtime_ns == stamp
    # the cached frames are the resized real frames, with the K that goes with them
    from sequences import open_sequence

    seq = open_sequence(kitchen_path, start=220, end=250, load_depth=False)
    import cv2

    ref = cv2.resize(seq[3].image, (111, 74), interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(cache.images()[3], ref)
    from depth.geometry import scale_intrinsics

    np.testing.assert_allclose(cache.K, scale_intrinsics(seq.K, 111 / 640, 74 / 480))
    # a different training size is a different cache
    other = build_datasets(_cfg(kitchen_path, tmp_path, width=64), progress=False, open_fn=_opener(opened))
    assert opened[2].decoded == 30 and other.sequences[0].directory != cache.directory


def test_interrupted_cache_build_resumes(tmp_path, kitchen_path):
    from sequences import open_sequence

    seq = open_sequence(kitchen_path, start=220, end=290, load_depth=False)
    broken = CountingSequence(seq, fail_after=40)
    with pytest.raises(KeyboardInterrupt):
        build_frame_cache(broken, tmp_path, (111, 74), threads=1, progress=False)
    partial = [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]
    assert len(partial) == 1 and np.load(partial[0] / "done.npy").sum() == 40
    resumed = CountingSequence(seq)
    cache = build_frame_cache(resumed, tmp_path, (111, 74), threads=2, progress=False)
    assert resumed.decoded == 30  # only the frames the first run did not finish
    assert not partial[0].exists()
    fresh = build_frame_cache(seq, tmp_path / "fresh", (111, 74), progress=False)
    np.testing.assert_array_equal(cache.images(), fresh.images())


def test_crop_mode_keeps_aspect_and_K(tmp_path, kitchen_path):
    from sequences import open_sequence

    seq = open_sequence(kitchen_path, start=220, end=224, load_depth=False)
    assert crop_box((640, 480), (96, 64), "crop") == (0, 26, 640, 427)  # 3:2 out of 4:3
    assert crop_box((1226, 370), (96, 32), "crop") == (58, 0, 1110, 370)
    cache = build_frame_cache(seq, tmp_path, (96, 64), resize="crop", progress=False)
    ref = cv2.resize(seq[1].image[26:26 + 427], (96, 64), interpolation=cv2.INTER_AREA)
    np.testing.assert_array_equal(cache.images()[1], ref)
    K = seq.K.copy()
    K[1, 2] -= 26
    np.testing.assert_allclose(cache.K, scale_intrinsics(K, 96 / 640, 64 / 427))
    with pytest.raises(ValueError, match="resize mode"):
        crop_box((640, 480), (96, 64), "pad")


def _project(K, P):
    p = K @ P
    return p[:2] / p[2]


@pytest.mark.parametrize("box,size", [((0, 0, 640, 480), (111, 74)), ((0, 26, 640, 427), (96, 64)), ((10, 20, 300, 200), (150, 100))])
def test_map_between_views_follows_K(box, size):
    """A map aligned with one view, carried into a cropped/resized view through the two K, puts a
    point's value where the second K projects the point."""
    K_src = np.array([[532.0, 0, 313.0], [0, 530.0, 239.0], [0, 0, 1]])
    K_dst = resize_intrinsics(K_src, box, size)
    P = np.array([-0.2, -0.16, 1.0])  # inside every box
    v, u = np.mgrid[0:480, 0:640].astype(np.float32)
    src_uv = _project(K_src, P)
    src = np.exp(-((u - src_uv[0]) ** 2 + (v - src_uv[1]) ** 2) / (2 * 12.0**2)).astype(np.float32)
    out = map_between(src, K_src, K_dst, size)
    assert out.shape == (size[1], size[0])
    vv, uu = np.mgrid[0:size[1], 0:size[0]]
    c = np.array([(out * uu).sum() / out.sum(), (out * vv).sum() / out.sum()])
    np.testing.assert_allclose(c, _project(K_dst, P), atol=0.05)
    # a plain crop + shrink is area-averaged exactly as the frame cache resizes images
    x0, y0, w, h = box
    np.testing.assert_allclose(out, cv2.resize(src[y0:y0 + h, x0:x0 + w], size, interpolation=cv2.INTER_AREA), atol=1e-6)


def test_unregistered_depth_is_not_cached(tmp_path, kitchen_path):
    from sequences import open_sequence

    seq = open_sequence(kitchen_path, end=3, register_depth=False)  # 7-Scenes depth in the depth camera
    with pytest.warns(UserWarning, match="not registered"):
        cache = build_frame_cache(seq, tmp_path, (96, 64), progress=False)
    assert not cache.has_depth and cache.depth() is None
    registered = build_frame_cache(open_sequence(kitchen_path, end=3), tmp_path, (96, 64), progress=False)
    assert registered.has_depth and registered.depth().shape == (3, 64, 96)
