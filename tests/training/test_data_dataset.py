"""SnippetDataset on real frames: deterministic augmentation with the K it implies, the static
filter and splits applied, a DataLoader with two workers, mixed sequences collating."""

import numpy as np
import pytest
import torch
from torch.utils.data import default_collate

from training.data import (
    DataConfig,
    SequenceSpec,
    StaticFilterConfig,
    build_datasets,
    make_loader,
    set_loader_epoch,
    snippet_frames,
)
from training.data.augment import affine_matrix, transform_intrinsics
from training.data.frame_cache import CachedSequence


@pytest.fixture(scope="module")
def kitchen_path(shared_data):
    return str(shared_data / "7scenes_redkitchen_0-499")


def _cfg(path, tmp, **kw):
    base = dict(
        sequences=[SequenceSpec(path, {"start": 220, "end": 250})],
        width=96, height=64, cache_dir=str(tmp), load_depth_gt=False, num_workers=2,
    )
    base.update(kw)
    return DataConfig(**base)


def test_samples_deterministic_and_augmented(tmp_path, kitchen_path):
    splits = build_datasets(_cfg(kitchen_path, tmp_path), progress=False)
    ds = splits.train
    s = ds[3]
    assert s["tgt"].shape == (3, 64, 96) and s["refs"].shape == (2, 3, 64, 96)
    assert s["tgt"].dtype == torch.float32 and 0.0 <= s["tgt"].min() and s["tgt"].max() <= 1.0
    assert s["K"].shape == (3, 3) and s["K"].dtype == torch.float32
    assert "pseudo_depth" not in s
    assert not {"depth_gt", "mask", "T_ref_tgt_gt", "has_pose_gt"} & set(s)  # no ground truth in training samples
    # the same snippet with ground truth, for evaluation: identical images and K, plus the poses
    g = ds.with_ground_truth()[3]
    assert torch.equal(g["tgt"], s["tgt"]) and torch.equal(g["K"], s["K"])
    assert g["T_ref_tgt_gt"].shape == (2, 4, 4) and bool(g["has_pose_gt"])
    # K is the one the drawn augmentation implies
    p = ds.params_for(3, 0)
    cache = splits.sequences[0]
    A = affine_matrix(p, cache.size, ds.size)
    np.testing.assert_allclose(s["K"].numpy(), transform_intrinsics(cache.K, A, p.flip), rtol=1e-6)
    assert bool(s["flipped"]) == p.flip
    # the snippet is (t, t - k, t + k) of the right frames
    t = int(s["frame"])
    assert ds.index[3, 1] == t
    # same seed, index and epoch -> identical sample; another index or epoch -> another augmentation
    again = ds[(3, 0)]
    for key in s:
        assert torch.equal(s[key], again[key]), key
    params = [ds.params_for(i, 0) for i in range(len(ds))]
    assert len(set(params)) == len(ds)
    assert ds.params_for(3, 1) != p
    ds.set_epoch(1)
    assert not torch.equal(ds[3]["tgt"], s["tgt"])
    from training.data.dataset import SnippetDataset

    other_seed = SnippetDataset(ds.sequences, ds.index, ds.cfg, augment=True, seed=ds.seed + 1)
    assert other_seed.params_for(3, 0) != p


def test_static_filter_and_range_split(tmp_path, kitchen_path):
    # frames 220..249: frames 227/228, 233/234, 239/240, 244/245 are repeated frames in the excerpt
    cfg = _cfg(kitchen_path, tmp_path, val_split="range", val_fraction=0.2)
    splits = build_datasets(cfg, progress=False)
    assert splits.possible_targets == [28]
    assert splits.kept_targets[0] <= 28 - 8  # each repeated pair removes its two snippets
    used = {int(t) for t in splits.train.index[:, 1]} | {int(t) for t in splits.val.index[:, 1]}
    for a in (7, 13, 19, 24):  # local indices of the first frame of each repeated pair
        assert a not in used and a + 1 not in used
    train_frames = set(snippet_frames(splits.train.index, 1).ravel())
    val_frames = set(snippet_frames(splits.val.index, 1).ravel())
    assert train_frames and val_frames and not train_frames & val_frames
    assert max(train_frames) < min(val_frames)
    v = splits.val[0]
    assert not bool(v["flipped"])
    np.testing.assert_allclose(
        v["K"].numpy(), transform_intrinsics(splits.sequences[0].K, affine_matrix(splits.val.params_for(0, 0), splits.sequences[0].size, (96, 64)), False), rtol=1e-6
    )
    # without the filter every target is there
    nofilter = build_datasets(_cfg(kitchen_path, tmp_path, static_filter=StaticFilterConfig(measure="none")), progress=False)
    assert len(nofilter.train) == 28


def test_loader_with_two_workers(tmp_path, kitchen_path):
    splits = build_datasets(_cfg(kitchen_path, tmp_path), progress=False)
    ds = splits.train
    loader = make_loader(ds, batch_size=4, num_workers=2, seed=5)
    seen = []
    for epoch in range(2):
        set_loader_epoch(loader, epoch)
        batches = list(loader)
        assert len(batches) == len(ds) // 4
        b = batches[0]
        assert b["tgt"].shape == (4, 3, 64, 96) and b["refs"].shape == (4, 2, 3, 64, 96) and b["K"].shape == (4, 3, 3)
        # what the workers delivered is exactly the sample of (index, epoch), computed here
        for j in range(4):
            direct = ds[(int(b["index"][j]), epoch)]
            assert torch.equal(b["tgt"][j], direct["tgt"]) and torch.equal(b["K"][j], direct["K"])
        seen.append(torch.cat([x["index"] for x in batches]))
    assert not torch.equal(seen[0], seen[1])  # reshuffled per epoch
    assert sorted(seen[0].tolist()) == sorted(set(seen[0].tolist()))  # no repeats within an epoch
    # two ranks of a DDP run see disjoint halves
    r0 = torch.cat([b["index"] for b in make_loader(ds, 2, num_workers=0, rank=0, world_size=2)])
    r1 = torch.cat([b["index"] for b in make_loader(ds, 2, num_workers=0, rank=1, world_size=2)])
    assert not set(r0.tolist()) & set(r1.tolist())
    with pytest.raises(ValueError, match="cannot fill one batch"):
        make_loader(ds, batch_size=1000)


def test_sequence_split_mixes_datasets(tmp_path, kitchen_path, shared_data):
    kitti = str(shared_data / "kitti07_0-159")
    cfg = _cfg(kitchen_path, tmp_path, load_depth_gt=True, val_split="sequence", val_sequences=["kitti07_0-159"],
               sequences=[SequenceSpec(kitchen_path, {"start": 220, "end": 235}), SequenceSpec(kitti, {"end": 12})])
    splits = build_datasets(cfg, progress=False)
    assert set(splits.train.index[:, 0].tolist()) == {0} and set(splits.val.index[:, 0].tolist()) == {1}
    assert "depth_gt" not in splits.train[0]
    kitchen_sample, kitti_sample = splits.train.with_ground_truth()[0], splits.val[0]
    assert bool(kitchen_sample["has_depth_gt"]) and not bool(kitti_sample["has_depth_gt"])
    assert float(kitti_sample["depth_gt"].abs().sum()) == 0.0
    batch = default_collate([kitchen_sample, kitti_sample])  # samples from both sequences collate
    assert batch["tgt"].shape == (2, 3, 64, 96) and batch["depth_gt"].shape == (2, 1, 64, 96)
    assert not torch.equal(batch["K"][0], batch["K"][1])  # each keeps its own intrinsics
    # kitti is grey: the three channels are equal after caching
    assert torch.equal(kitti_sample["tgt"][0], kitti_sample["tgt"][1])
    valid = kitchen_sample["depth_gt"] > 0
    assert 0.3 < float(valid.float().mean()) and 0.3 < float(kitchen_sample["depth_gt"][valid].median()) < 6.0


def test_clear_errors(tmp_path, kitchen_path):
    with pytest.raises(ValueError, match="data.sequences is empty"):
        build_datasets(DataConfig(cache_dir=str(tmp_path)), progress=False)
    with pytest.raises(ValueError, match="pseudo_depth.teacher is empty"):
        build_datasets(_cfg(kitchen_path, tmp_path), require_pseudo_depth=True, progress=False)
    with pytest.raises(ValueError, match="option 'size'"):
        build_datasets(_cfg(kitchen_path, tmp_path, sequences=[SequenceSpec(kitchen_path, {"size": [320, 256]})]), progress=False)
    with pytest.raises(ValueError, match="no training snippets.*lower the threshold"):
        build_datasets(_cfg(kitchen_path, tmp_path, static_filter=StaticFilterConfig(min_motion=1e6)), progress=False)
    with pytest.raises(ValueError, match="not a frame cache"):
        CachedSequence(tmp_path)


def test_empty_validation_split_is_an_error(tmp_path, kitchen_path):
    cfg = _cfg(kitchen_path, tmp_path, val_split="range", val_fraction=0.05, frame_skip=2,
               static_filter=StaticFilterConfig(measure="none"))
    with pytest.raises(ValueError, match="validation split .* has no snippets"):
        build_datasets(cfg, progress=False)
