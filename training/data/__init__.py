"""Training data: three-frame snippets from any sequence `sequences` opens, decoded once into a
memory-mapped cache, filtered for a static camera, split, augmented with exact intrinsics.

Typical use (the trainer)::

    from training.data import DataConfig, build_datasets, make_loader, set_loader_epoch
    cfg = DataConfig(sequences=["/data/tum/rgbd_dataset_freiburg3_walking_xyz"], width=320, height=256,
                     frame_skip=2, val_split="range",
                     pseudo_depth=PseudoDepthConfig(teacher="folder:{seq}/leres"))
    splits = build_datasets(cfg, require_pseudo_depth=True)
    loader = make_loader(splits.train, batch_size=4, rank=rank, world_size=world_size)
    for epoch in range(epochs):
        set_loader_epoch(loader, epoch)
        for batch in loader: ...
"""

from training.data.augment import AugmentParams, JitterParams, affine_matrix, apply_color_jitter, sample_params, transform_intrinsics
from training.data.build import build_datasets, cache_sequences
from training.data.config import (
    PRESETS,
    AugmentConfig,
    ColorJitterConfig,
    DataConfig,
    SequenceSpec,
    StaticFilterConfig,
    check_size,
    preset_size,
)
from training.data.dataset import DataSplits, SnippetDataset
from training.data.frame_cache import CachedSequence, build_frame_cache, default_cache_root
from training.data.loader import EpochSampler, make_loader, set_loader_epoch
from training.data.motion import moving_targets, pair_motion, sequence_motion
from training.data.snippets import snippet_frames, snippet_index, snippet_targets
from training.data.split import range_split, sequence_split
from training.pseudo_depth.config import PseudoDepthConfig

__all__ = [
    "PRESETS", "AugmentConfig", "AugmentParams", "CachedSequence", "ColorJitterConfig", "DataConfig",
    "DataSplits", "EpochSampler", "JitterParams", "PseudoDepthConfig", "SequenceSpec", "SnippetDataset",
    "StaticFilterConfig", "affine_matrix", "apply_color_jitter", "build_datasets", "build_frame_cache",
    "cache_sequences", "check_size", "default_cache_root", "make_loader", "moving_targets", "pair_motion",
    "preset_size", "range_split", "sample_params", "sequence_motion", "sequence_split", "set_loader_epoch",
    "snippet_frames", "snippet_index", "snippet_targets", "transform_intrinsics",
]
