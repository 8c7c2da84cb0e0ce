"""The training dataset: three-frame snippets from cached sequences, augmented, as tensors.

A sample is a dict:
- ``tgt`` (3, H, W) float32 in [0, 1]; ``refs`` (2, 3, H, W): frames t - k and t + k, in that order;
- ``K`` (3, 3) float32, the intrinsics of these (augmented) images;
- ``pseudo_depth`` (1, H, W) float32 of the target, when the data has a teacher (depth-like, median ~1);
- ``index`` (the dataset index), ``sequence`` and ``frame`` (which target it is), ``flipped``.

Ground truth only in a dataset built with ``ground_truth=True`` (the validation split of
``build_datasets``, or ``train.with_ground_truth()`` for an in-sample evaluation): the training
split's samples carry none of the following, so no loss can read them.
- ``depth_gt`` (1, H, W) float32 metres (0 = invalid) and ``has_depth_gt``; ``mask`` (1, H, W) float32
  (1 = moving object) and ``has_mask`` — when some sequence has them (and ``load_depth_gt`` /
  ``load_masks``); zeros (and False) for sequences that do not, so batches mixing sequences still collate;
- ``T_ref_tgt_gt`` (2, 4, 4) float32 ground-truth relative poses of the two references (mirrored,
  S T S with S = diag(-1, 1, 1, 1), when the snippet is flipped) and ``has_pose_gt`` — when some
  sequence has ground truth; identity (and False) where a pose is missing.

Augmentation is drawn from ``np.random.default_rng([seed, epoch, index])``: the same (seed, epoch,
index) gives the same sample in any process, worker or DDP rank. The epoch comes with the index
(``EpochSampler`` yields ``(index, epoch)``) or from ``set_epoch`` when the index is a plain int.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import Dataset

from training.data.augment import AugmentParams, affine_matrix, apply_color_jitter, sample_params, transform_intrinsics, warp
from training.data.config import DataConfig
from training.data.frame_cache import CachedSequence


class SnippetDataset(Dataset):
    """Map-style dataset over an index of (sequence, target) pairs (see the module docstring)."""

    def __init__(self, sequences: list[CachedSequence], index: np.ndarray, cfg: DataConfig, *, augment: bool,
                 pseudo_depth: list[str | None] | None = None, seed: int | None = None, ground_truth: bool = False):
        self.sequences = sequences
        self.index = np.asarray(index, dtype=np.int64).reshape(-1, 2)
        self.cfg = cfg
        self.size = cfg.size
        self.frame_skip = cfg.frame_skip
        self.augment = bool(augment)
        self.pseudo_depth = pseudo_depth  # per sequence: array name in its cache, or None
        if pseudo_depth is not None and len(pseudo_depth) != len(sequences):
            raise ValueError("pseudo_depth must name one array per sequence")
        self.seed = cfg.seed if seed is None else int(seed)
        self.epoch = 0
        self.ground_truth = bool(ground_truth)  # evaluation data only: never for the training split
        self.with_depth_gt = self.ground_truth and cfg.load_depth_gt and any(s.has_depth for s in sequences)
        self.with_masks = self.ground_truth and cfg.load_masks and any(s.has_masks for s in sequences)
        self.with_pseudo_depth = pseudo_depth is not None and all(p is not None for p in pseudo_depth)
        self.with_poses = self.ground_truth and any(s.has_poses for s in sequences)

    def __len__(self) -> int:
        return len(self.index)

    def with_ground_truth(self) -> "SnippetDataset":
        """The same snippets, augmentation and seed, with ground truth in every sample: for evaluating
        on these snippets (in-sample when this is the training split) and tests, never for training."""
        ds = SnippetDataset(self.sequences, self.index, self.cfg, augment=self.augment, pseudo_depth=self.pseudo_depth,
                            seed=self.seed, ground_truth=True)
        ds.epoch = self.epoch
        return ds

    def set_epoch(self, epoch: int) -> None:
        """The epoch used for plain integer indices (no effect on keys that carry their epoch)."""
        self.epoch = int(epoch)

    def params_for(self, index: int, epoch: int) -> AugmentParams:
        if not self.augment:
            return AugmentParams()
        rng = np.random.default_rng([self.seed, int(epoch), int(index)])
        return sample_params(rng, self.cfg.augment, self.size)

    def __getitem__(self, key) -> dict[str, torch.Tensor]:
        index, epoch = key if isinstance(key, (tuple, list)) else (key, self.epoch)
        index = int(index)
        if not -len(self) <= index < len(self):
            raise IndexError(f"snippet index {index} out of range for {len(self)} snippets")
        index %= len(self)
        s, t = (int(v) for v in self.index[index])
        seq = self.sequences[s]
        k = self.frame_skip
        params = self.params_for(index, epoch)
        A = affine_matrix(params, seq.size, self.size)

        images = seq.images()
        frames = np.stack([warp(images[f], A, self.size) for f in (t, t - k, t + k)])
        x = frames.astype(np.float32) * np.float32(1.0 / 255.0)
        x = apply_color_jitter(x, params.jitter)
        x = torch.from_numpy(np.ascontiguousarray(x.transpose(0, 3, 1, 2)))
        K = transform_intrinsics(seq.K, A, params.flip)
        out = {
            "tgt": x[0],
            "refs": x[1:],
            "K": torch.from_numpy(K.astype(np.float32)),
            "index": torch.tensor(index, dtype=torch.int64),
            "sequence": torch.tensor(s, dtype=torch.int64),
            "frame": torch.tensor(t, dtype=torch.int64),
            "flipped": torch.tensor(params.flip),
        }
        if self.with_pseudo_depth:
            pd = seq.array(self.pseudo_depth[s])[t]
            out["pseudo_depth"] = torch.from_numpy(warp(pd, A, self.size)[None].astype(np.float32))
        w, h = self.size
        if self.with_depth_gt:
            depth = seq.depth()
            d = warp(depth[t], A, self.size, nearest=True) if depth is not None else np.zeros((h, w), np.float32)
            out["depth_gt"] = torch.from_numpy(d[None].astype(np.float32))
            out["has_depth_gt"] = torch.tensor(depth is not None)
        if self.with_masks:
            masks = seq.masks()
            m = warp(masks[t], A, self.size, nearest=True) if masks is not None else np.zeros((h, w), np.uint8)
            out["mask"] = torch.from_numpy(m[None].astype(np.float32))
            out["has_mask"] = torch.tensor(masks is not None)
        if self.with_poses:
            out["T_ref_tgt_gt"], out["has_pose_gt"] = self._relative_poses(seq, t, params.flip)
        return out

    def _relative_poses(self, seq: CachedSequence, t: int, flip: bool):
        poses = seq.gt_poses()
        k = self.frame_skip
        T_w_tgt = poses[t]
        rel = np.tile(np.eye(4), (2, 1, 1))
        ok = bool(np.isfinite(T_w_tgt).all())
        for j, r in enumerate((t - k, t + k)):
            T_w_ref = poses[r]
            if ok and np.isfinite(T_w_ref).all():
                rel[j] = np.linalg.solve(T_w_ref, T_w_tgt)  # T_ref_tgt = T_w_ref^-1 T_w_tgt
            else:
                ok = False
        if not ok:
            rel = np.tile(np.eye(4), (2, 1, 1))
        elif flip:
            rel = _MIRROR4 @ rel @ _MIRROR4
        return torch.from_numpy(rel.astype(np.float32)), torch.tensor(ok)


_MIRROR4 = np.diag([-1.0, 1.0, 1.0, 1.0])


@dataclass
class DataSplits:
    """What ``build_datasets`` returns: the datasets and what they were built from."""

    train: SnippetDataset
    val: SnippetDataset | None
    sequences: list[CachedSequence]
    kept_targets: list[int]  # per sequence: targets left by the static filter (before the split)
    possible_targets: list[int]  # per sequence: targets with both references inside the sequence

    def describe(self) -> dict:
        return {
            "sequences": [
                {"name": s.name, "path": s.path, "frames": len(s), "cache": str(s.directory),
                 "targets": possible, "kept_by_static_filter": kept}
                for s, kept, possible in zip(self.sequences, self.kept_targets, self.possible_targets)
            ],
            "train_snippets": len(self.train),
            "val_snippets": len(self.val) if self.val is not None else 0,
            "size": list(self.train.size),
            "frame_skip": self.train.frame_skip,
            "pseudo_depth": self.train.with_pseudo_depth,
        }
