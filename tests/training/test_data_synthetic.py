"""End to end on a generated sequence with exact depth, poses, masks and simulated pseudo-depth:
augmented samples are geometrically consistent (a reference warped with the ground-truth depth and
pose, through the sample's K, reproduces the target, flips included), and the synthetic teacher's
pseudo-depth arrives aligned with the target and untouched by colour jitter."""

import dataclasses

import numpy as np
import pytest
import torch

from depth.geometry import inverse_warp
from training.data import AugmentConfig, ColorJitterConfig, DataConfig, PseudoDepthConfig, SequenceSpec, StaticFilterConfig, build_datasets
from training.pseudo_depth import PseudoDepthMissing


@pytest.fixture(scope="module")
def synth_seq(tmp_path_factory):
    from sequences.synth import SynthConfig, generate_sequence

    out = tmp_path_factory.mktemp("synth") / "room"
    generate_sequence(out, SynthConfig(frames=14, width=128, height=96, movers=1, seed=3), progress=False)
    return out


def _cfg(seq, tmp, **kw):
    base = dict(
        sequences=[SequenceSpec(str(seq))], width=96, height=64, cache_dir=str(tmp / "frames"),
        frame_skip=2, static_filter=StaticFilterConfig(measure="none"),
        augment=AugmentConfig(scale_max=1.3, hflip_prob=0.5),
        pseudo_depth=PseudoDepthConfig(teacher="synthetic", cache_dir=str(tmp / "pd"), compute_missing=True),
    )
    base.update(kw)
    return DataConfig(**base)


def _photometric_error(sample, K=None, T=None):
    """Mean |target - reference warped into the target| over static pixels with depth, both refs."""
    K = sample["K"] if K is None else K
    T = sample["T_ref_tgt_gt"] if T is None else T
    tgt, depth = sample["tgt"][None], sample["depth_gt"][None]
    errs = []
    for j in range(2):
        warped, valid = inverse_warp(sample["refs"][j][None], depth, T[j][None], K[None])
        ok = (valid > 0) & (depth > 0) & (sample["mask"][None] < 0.5)
        errs.append((warped - tgt).abs().mean(1, keepdim=True)[ok].mean())
    return float(torch.stack(errs).mean())


@pytest.mark.parametrize("resize", ["stretch", "crop"])
def test_augmented_samples_are_geometrically_consistent(synth_seq, tmp_path, resize):
    ds = build_datasets(_cfg(synth_seq, tmp_path, resize=resize), progress=False).train.with_ground_truth()
    assert bool(ds[0]["has_pose_gt"]) and bool(ds[0]["has_depth_gt"]) and bool(ds[0]["has_mask"])
    flips = 0
    mirror = torch.diag(torch.tensor([-1.0, 1, 1, 1]))
    for i in range(len(ds)):
        s = ds[i]
        p = ds.params_for(i, 0)
        flips += p.flip
        err = _photometric_error(s)
        assert err < 0.02, (i, p, err)
        # there is motion to get wrong: without the pose the error is several times larger
        assert _photometric_error(s, T=torch.eye(4).expand(2, 4, 4)) > 3 * err
        # a focal length that missed the scale-up (x 1.3) is clearly worse
        K_wrong = s["K"].clone()
        K_wrong[:2, :2] *= 1.3
        assert _photometric_error(s, K=K_wrong) > 1.4 * err
        # a flipped snippet needs the mirrored pose (and an unflipped one must not get it)
        assert _photometric_error(s, T=mirror @ s["T_ref_tgt_gt"] @ mirror) > 3 * err
    assert 0 < flips < len(ds)  # both kinds were checked


@pytest.mark.parametrize("resize", ["stretch", "crop"])
def test_synthetic_pseudo_depth_is_aligned_and_not_jittered(synth_seq, tmp_path, resize):
    cfg = _cfg(synth_seq, tmp_path, resize=resize)
    splits = build_datasets(cfg, require_pseudo_depth=True, progress=False)
    ds = splits.train.with_ground_truth()
    assert ds.with_pseudo_depth
    jitter = dataclasses.replace(cfg.augment, color_jitter=ColorJitterConfig(enabled=True, brightness=0.4, hue=0.1))
    ds_jit = build_datasets(dataclasses.replace(cfg, augment=jitter), progress=False).train
    for i in range(len(ds)):
        s, sj = ds[i], ds_jit[i]
        pd, gt = s["pseudo_depth"][0], s["depth_gt"][0]
        assert pd.shape == gt.shape == (64, 96) and float(pd.min()) > 0
        ok = gt > 0
        corr = np.corrcoef(pd[ok].numpy(), gt[ok].numpy())[0, 1]
        assert corr > 0.8, (i, corr)  # the teacher's map lies on the target (its scale/shift unknown)
        flipped_corr = np.corrcoef(pd.flip(-1)[ok].numpy(), gt[ok].numpy())[0, 1]
        assert flipped_corr < corr - 0.1  # ... and a mirrored map would not
        assert torch.equal(sj["pseudo_depth"], s["pseudo_depth"]) and torch.equal(sj["K"], s["K"])
        assert not torch.equal(sj["tgt"], s["tgt"])  # jitter changed the colours only


def test_ground_truth_only_in_the_validation_split(synth_seq, tmp_path):
    # the synthetic sequence has depth, masks and poses: the validation split carries all three, the
    # training split none (no loss can read them), and with_ground_truth() adds them for evaluation
    splits = build_datasets(_cfg(synth_seq, tmp_path, val_split="range", val_fraction=0.3), progress=False)
    gt_keys = {"depth_gt", "has_depth_gt", "mask", "has_mask", "T_ref_tgt_gt", "has_pose_gt"}
    for i in range(len(splits.train)):
        assert not gt_keys & set(splits.train[i]), i
    v = splits.val[0]
    assert gt_keys <= set(v) and bool(v["has_depth_gt"]) and bool(v["has_mask"]) and bool(v["has_pose_gt"])
    assert float(v["depth_gt"].max()) > 0
    assert gt_keys <= set(splits.train.with_ground_truth()[0])
    batch = next(iter(torch.utils.data.DataLoader(splits.train, batch_size=2)))
    assert not gt_keys & set(batch)


def test_missing_synthetic_pseudo_depth(synth_seq, tmp_path):
    cfg = _cfg(synth_seq, tmp_path)
    cfg.pseudo_depth = dataclasses.replace(cfg.pseudo_depth, cache_dir=str(tmp_path / "empty"), compute_missing=False)
    with pytest.raises(PseudoDepthMissing) as err:
        build_datasets(cfg, require_pseudo_depth=True, progress=False)
    msg = str(err.value)
    assert "14 of 14 frames have no pseudo-depth for teacher synthetic" in msg
    assert "first missing: 0.000000, 0.033333, 0.066667" in msg
    assert f"scvo pseudo-depth {synth_seq} --teacher synthetic --cache-dir {tmp_path / 'empty'}" in msg


def test_coarse_pseudo_depth_is_announced(synth_seq, tmp_path):
    cfg = _cfg(synth_seq, tmp_path)
    cfg.pseudo_depth = dataclasses.replace(cfg.pseudo_depth, storage_size=(48, 32))
    with pytest.warns(UserWarning, match="coarser than the training frames need"):
        ds = build_datasets(cfg, require_pseudo_depth=True, progress=False).train
    assert ds[0]["pseudo_depth"].shape == (1, 64, 96)
