"""Pseudo-depth: run a frozen teacher once per frame, cache its output, hand it to training.

See ``teachers.py`` for the teachers and the format of precomputed maps, ``convert.py`` for what
"depth-like" means and how disparity is converted, ``cache.py`` for the on-disk layout.
"""

from training.pseudo_depth.cache import (
    PseudoDepthCache,
    PseudoDepthMissing,
    PseudoDepthRun,
    cache_directory,
    compute_pseudo_depth,
)
from training.pseudo_depth.config import PseudoDepthConfig
from training.pseudo_depth.convert import to_depth_like
from training.pseudo_depth.teachers import (
    FolderTeacher,
    OnnxTeacher,
    SyntheticTeacher,
    Teacher,
    TorchScriptTeacher,
    make_teacher,
    parse_teacher_spec,
    read_depth_map,
    teacher_name,
)


def cache_for(seq_path, seq_name: str, cfg: PseudoDepthConfig) -> PseudoDepthCache:
    """The cache that ``scvo pseudo-depth`` with ``cfg`` writes for one sequence."""
    name = teacher_name(cfg)
    return PseudoDepthCache(cache_directory(seq_path, seq_name, name, cfg.cache_dir), name)


def command_hint(seq_path, cfg: PseudoDepthConfig) -> str:
    """The `scvo pseudo-depth ...` command line that fills the cache ``cfg`` names."""
    parts = ["scvo pseudo-depth", str(seq_path), "--teacher", cfg.teacher or "SPEC"]
    if cfg.kind != "depth":
        parts += ["--kind", cfg.kind]
    if cfg.name:
        parts += ["--name", cfg.name]
    if cfg.cache_dir:
        parts += ["--cache-dir", str(cfg.cache_dir)]
    return " ".join(parts)


__all__ = [
    "FolderTeacher",
    "OnnxTeacher",
    "PseudoDepthCache",
    "PseudoDepthConfig",
    "PseudoDepthMissing",
    "PseudoDepthRun",
    "SyntheticTeacher",
    "Teacher",
    "TorchScriptTeacher",
    "cache_directory",
    "cache_for",
    "command_hint",
    "compute_pseudo_depth",
    "make_teacher",
    "parse_teacher_spec",
    "read_depth_map",
    "teacher_name",
    "to_depth_like",
]
