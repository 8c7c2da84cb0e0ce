"""From a DataConfig to train/validation datasets: open, cache, filter, split, attach pseudo-depth."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from training.data.config import DataConfig
from training.data.dataset import DataSplits, SnippetDataset
from training.data.frame_cache import CachedSequence, build_frame_cache, default_cache_root
from training.data.motion import moving_targets
from training.data.snippets import snippet_index, snippet_targets
from training.data.split import range_split, sequence_split


def _open(spec, cfg: DataConfig):
    from sequences import open_sequence

    if "size" in spec.options:
        raise ValueError(f"{spec.path}: sequence option 'size' is set by the data config (width/height), remove it")
    options = dict(spec.options)
    if not cfg.load_depth_gt:
        options.setdefault("load_depth", False)  # depth decoding (and registration) is most of the read time
    return open_sequence(spec.path, **options)


def cache_sequences(cfg: DataConfig, progress: bool = True, open_fn=None) -> tuple[list, list[CachedSequence]]:
    """Open every configured sequence and build (or reuse) its frame cache."""
    if not cfg.sequences:
        raise ValueError("data.sequences is empty: give at least one sequence path")
    open_fn = open_fn or (lambda spec: _open(spec, cfg))
    root = Path(cfg.cache_dir) if cfg.cache_dir else default_cache_root()
    opened, cached = [], []
    from sequences.intrinsics import require_stated_intrinsics

    for spec in cfg.sequences:
        seq = open_fn(spec)
        require_stated_intrinsics(
            seq, cfg.accept_guessed_intrinsics, "training",
            remedy="put a cam.txt (3x3 K) beside the frames or set the sequence's options K "
                   "(data.sequences: [{path: ..., options: {K: [fx, fy, cx, cy]}}])",
        )
        opened.append(seq)
        cached.append(build_frame_cache(seq, root, cfg.cache_size(), cfg.resize, threads=max(1, cfg.num_workers),
                                        progress=progress))
    return opened, cached


def _targets_kept(cfg: DataConfig, c: CachedSequence, progress: bool) -> np.ndarray | None:
    f = cfg.static_filter
    if f.measure == "none":
        return None
    motion = c.motion(cfg.frame_skip, f.measure, f.analysis_width, cfg.size, progress=progress)
    return moving_targets(motion, len(c), cfg.frame_skip, f.min_motion)


def _pseudo_depth_arrays(cfg: DataConfig, opened, cached, require: bool, progress: bool) -> list[str] | None:
    from training.pseudo_depth import cache_for, command_hint, compute_pseudo_depth, make_teacher

    pcfg = cfg.pseudo_depth
    if not pcfg.teacher:
        if require:
            raise ValueError("this training mode needs pseudo-depth but data.pseudo_depth.teacher is empty "
                             "(e.g. 'synthetic', 'folder:PATH', 'torchscript:FILE', 'onnx:FILE')")
        return None
    teacher = None
    names = []
    for seq, c in zip(opened, cached):
        pcache = cache_for(seq.path, seq.name, pcfg)
        if pcfg.compute_missing and pcache.missing(c.frame_ids):
            teacher = teacher or make_teacher(pcfg)
            compute_pseudo_depth(seq, teacher, pcache, storage_size=pcfg.storage_size, progress=progress)
        pcache.require(c.frame_ids, hint=command_hint(seq.path, pcfg))
        names.append(c.pseudo_depth_array(pcache, progress=progress))
    return names


def build_datasets(cfg: DataConfig, *, require_pseudo_depth: bool = False, progress: bool = True,
                   open_fn=None) -> DataSplits:
    """Build the train (augmented, no ground truth in its samples) and validation (not augmented, with
    ground truth; None for val_split 'none') datasets.

    ``require_pseudo_depth``: the training mode needs pseudo-depth (V3); frames without it are a
    PseudoDepthMissing error naming the count, the first frames and the command that fills the cache.
    ``open_fn(spec) -> Sequence`` replaces ``sequences.open_sequence`` (tests, custom readers).
    """
    opened, cached = cache_sequences(cfg, progress, open_fn)
    k = cfg.frame_skip
    keeps = [_targets_kept(cfg, c, progress) for c in cached]
    if cfg.val_split == "sequence":
        is_val = sequence_split([s.path for s in cfg.sequences], [c.name for c in cached], cfg.val_sequences,
                                cfg.val_fraction)
    else:
        is_val = [False] * len(cached)
    train_t, val_t = [], []
    for c, keep, held_out in zip(cached, keeps, is_val):
        n = len(c)
        if cfg.val_split == "range":
            (a, b), (va, vb) = range_split(n, cfg.val_fraction)
            train_t.append(snippet_targets(n, k, a, b, keep))
            val_t.append(snippet_targets(n, k, va, vb, keep))
        elif held_out:
            train_t.append(np.zeros(0, np.int64))
            val_t.append(snippet_targets(n, k, keep=keep))
        else:
            train_t.append(snippet_targets(n, k, keep=keep))
            val_t.append(np.zeros(0, np.int64))
    train_index = snippet_index(train_t)
    if len(train_index) == 0:
        kept = [int(kp.sum()) if kp is not None else len(c) - 2 * k for c, kp in zip(cached, keeps)]
        raise ValueError(
            f"no training snippets: {len(cached)} sequence(s) with {[len(c) for c in cached]} frames, frame_skip {k}, "
            f"{kept} targets left by the static filter (min_motion {cfg.static_filter.min_motion} "
            f"{cfg.static_filter.measure}); lower the threshold or the frame skip"
        )
    if cfg.val_split != "none" and sum(len(t) for t in val_t) == 0:
        raise ValueError(
            f"the validation split ({cfg.val_split}, val_fraction {cfg.val_fraction}) has no snippets with frame_skip "
            f"{k}; raise val_fraction or hold out a longer sequence"
        )
    pseudo = _pseudo_depth_arrays(cfg, opened, cached, require_pseudo_depth, progress)
    # ground truth (depth, masks, poses) only in the validation split: no training batch carries it
    train = SnippetDataset(cached, train_index, cfg, augment=cfg.augment.enabled, pseudo_depth=pseudo)
    val = None
    if cfg.val_split != "none":
        val = SnippetDataset(cached, snippet_index(val_t), cfg, augment=False, pseudo_depth=pseudo, ground_truth=True)
    possible = [len(snippet_targets(len(c), k)) for c in cached]
    kept = [int(kp.sum()) if kp is not None else p for kp, p in zip(keeps, possible)]
    return DataSplits(train, val, cached, kept, possible)
