"""Snippet indexing (skip, boundaries, several sequences), train/val splits that share no frame,
and the data config (presets, size validation, YAML round trip)."""

import numpy as np
import pytest

from scvo_base.config import apply_overrides, config_from_dict, config_to_dict, load_config, save_config
from training.data.config import PRESETS, DataConfig, SequenceSpec, check_size, preset_size
from training.data.snippets import snippet_frames, snippet_index, snippet_targets
from training.data.split import range_split, sequence_split


def test_targets_respect_skip_and_boundaries():
    np.testing.assert_array_equal(snippet_targets(10, 1), np.arange(1, 9))
    np.testing.assert_array_equal(snippet_targets(10, 3), np.arange(3, 7))
    assert len(snippet_targets(6, 3)) == 0  # 2k + 1 = 7 frames needed
    np.testing.assert_array_equal(snippet_targets(20, 2, start=5, stop=12), [7, 8, 9])
    keep = np.zeros(10, bool)
    keep[[0, 4, 5, 9]] = True
    np.testing.assert_array_equal(snippet_targets(10, 1, keep=keep), [4, 5])  # 0 and 9 lack a reference
    with pytest.raises(ValueError, match="frame_skip"):
        snippet_targets(10, 0)


def test_index_concatenates_sequences():
    idx = snippet_index([snippet_targets(5, 1), snippet_targets(4, 1)])
    np.testing.assert_array_equal(idx, [[0, 1], [0, 2], [0, 3], [1, 1], [1, 2]])
    frames = snippet_frames(idx, 1)
    np.testing.assert_array_equal(frames[0], [0, 1, 2])
    assert snippet_index([]).shape == (0, 2)


@pytest.mark.parametrize("n,k,frac", [(100, 1, 0.1), (57, 3, 0.2), (500, 2, 0.05)])
def test_range_split_shares_no_frame(n, k, frac):
    (a, b), (va, vb) = range_split(n, frac)
    assert b == va and vb == n and a == 0
    train = snippet_frames(snippet_index([snippet_targets(n, k, a, b)]), k)
    val = snippet_frames(snippet_index([snippet_targets(n, k, va, vb)]), k)
    assert len(train) and len(val)
    assert not set(train.ravel()) & set(val.ravel())
    assert train.min() >= 0 and val.max() < n


def test_sequence_split():
    paths, names = ["/d/a", "/d/b", "/d/c"], ["a", "b", "c"]
    assert sequence_split(paths, names, ["b"], 0.1) == [False, True, False]
    assert sequence_split(paths, names, ["/d/c"], 0.1) == [False, False, True]
    assert sequence_split(paths, names, [], 0.1) == [False, False, True]  # at least one held out
    with pytest.raises(ValueError, match="match none"):
        sequence_split(paths, names, ["zzz"], 0.1)
    with pytest.raises(ValueError, match="at least 2"):
        sequence_split(paths[:1], names[:1], [], 0.1)
    with pytest.raises(ValueError, match="none is left"):
        sequence_split(paths, names, ["a", "b", "c"], 0.1)


def test_presets_are_network_sizes():
    assert PRESETS["kitti"] == (832, 256) and PRESETS["ddad"] == (640, 384)
    assert PRESETS["nyu"] == PRESETS["tum"] == PRESETS["bonn"] == (320, 256)
    for name, (w, h) in PRESETS.items():
        assert w % 32 == 0 and h % 32 == 0, name
        assert DataConfig.from_preset(name).size == (w, h)
    with pytest.raises(ValueError, match="unknown size preset"):
        preset_size("imagenet")


def test_size_validation_names_the_problem():
    with pytest.raises(ValueError, match=r"640x470: height 470 not a positive multiple of 32.*nearest valid size 640x480"):
        check_size(640, 470)
    with pytest.raises(ValueError, match=r"width 100 .*nearest valid size 96x64"):
        DataConfig(width=100, height=64)
    assert check_size(96, 64) == (96, 64)


def test_config_round_trip_and_validation(tmp_path):
    cfg = config_from_dict(
        DataConfig,
        {"sequences": ["/data/a", {"path": "/data/b", "options": {"depth_scale": 1000}}], "frame_skip": 2,
         "augment": {"scale_max": 1.2, "color_jitter": {"enabled": True}}, "static_filter": {"measure": "intensity"}},
    )
    assert cfg.sequences == [SequenceSpec("/data/a"), SequenceSpec("/data/b", {"depth_scale": 1000})]
    assert cfg.augment.color_jitter.enabled and cfg.static_filter.measure == "intensity"
    assert cfg.cache_size() == (384, 308)  # ceil(320 x 1.2), ceil(256 x 1.2)
    save_config(cfg, tmp_path / "data.yaml")
    assert load_config(DataConfig, tmp_path / "data.yaml") == cfg
    assert config_from_dict(DataConfig, config_to_dict(cfg)) == cfg
    assert apply_overrides(cfg, {"width": 160, "height": 128}).size == (160, 128)
    with pytest.raises(ValueError, match="frame_skip"):
        DataConfig(frame_skip=0)
    with pytest.raises(ValueError, match="scale"):
        config_from_dict(DataConfig, {"augment": {"scale_min": 0.8}})
    with pytest.raises(ValueError, match="val_split"):
        config_from_dict(DataConfig, {"val_split": "random"})
    with pytest.raises(ValueError, match="unknown key"):
        config_from_dict(DataConfig, {"frameskip": 2})
