"""Frame-to-keyframe alignment: dense direct RGB-D alignment (default) or Open3D's RGB-D odometry.

The VO loop uses one interface for both::

    aligner = make_aligner(AlignerConfig())          # method "direct" (default) or "open3d"
    aligner.set_keyframe(kf.image, kf.depth, kf.K)   # once per keyframe
    result = aligner.align(cur.image, cur.depth, T_kf_cur_init)   # per frame -> AlignResult
    if result.success: T_world_cur = T_world_kf @ result.T_kf_cur

``AlignResult.information`` is ready for a GTSAM ``BetweenFactorPose3(kf, cur, T_kf_cur, ...)``.
The default is the direct aligner, chosen by measurement (benches/bench_align.py: lower ATE of
frame-to-frame chaining on the real 7-Scenes excerpt, and faster, than Open3D's odometry).
Importing this package does not import open3d.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from vo.align.direct import (
    AlignConfig,
    AlignmentFrame,
    AlignmentReference,
    align,
    align_prepared,
    prepare_frame,
    prepare_reference,
)
from vo.align.open3d_odometry import Open3DOdometryConfig, open3d_align
from vo.align.result import REASONS, AlignResult, failed_result, information_left_to_gtsam, pose_error

__all__ = [
    "AlignConfig",
    "AlignerConfig",
    "AlignmentFrame",
    "AlignmentReference",
    "AlignResult",
    "DirectAligner",
    "Open3DAligner",
    "Open3DOdometryConfig",
    "REASONS",
    "align",
    "align_prepared",
    "information_left_to_gtsam",
    "make_aligner",
    "open3d_align",
    "pose_error",
    "prepare_frame",
    "prepare_reference",
]


@dataclass
class AlignerConfig:
    method: Literal["direct", "open3d"] = "direct"
    direct: AlignConfig = field(default_factory=AlignConfig)
    open3d: Open3DOdometryConfig = field(default_factory=Open3DOdometryConfig)

    def __post_init__(self):
        if self.method not in ("direct", "open3d"):
            raise ValueError(f"AlignerConfig.method must be 'direct' or 'open3d', got {self.method!r}")


class DirectAligner:
    """Dense direct alignment against the current keyframe (its pyramid is built once)."""

    method = "direct"

    def __init__(self, cfg: AlignConfig | None = None):
        self.cfg = cfg or AlignConfig()
        self.reference: AlignmentReference | None = None

    def set_keyframe(self, image: np.ndarray, depth: np.ndarray, K: np.ndarray, exclude_mask=None) -> None:
        """``exclude_mask``: keyframe pixels never used (e.g. the keyframe's dynamic mask)."""
        self.reference = prepare_reference(image, depth, K, self.cfg, exclude_mask)

    def align(
        self,
        image: np.ndarray,
        depth: np.ndarray | None,
        T_kf_cur_init: np.ndarray,
        exclude_mask=None,
        brightness_init: tuple[float, float] | None = None,
    ) -> AlignResult:
        """``exclude_mask``: current-frame pixels to ignore (e.g. its dynamic mask)."""
        if self.reference is None:
            return failed_result(T_kf_cur_init, "no_keyframe", self.method)
        return align(
            self.reference, image, depth, self.reference.K, T_kf_cur_init, self.cfg, exclude_mask, brightness_init
        )


class Open3DAligner:
    """Open3D's multi-scale RGB-D odometry with the same interface (needs depth for both frames).

    Masks are applied by invalidating the masked depth pixels, Open3D's only input for it.
    """

    method = "open3d"

    def __init__(self, cfg: Open3DOdometryConfig | None = None):
        self.cfg = cfg or Open3DOdometryConfig()
        self._kf = None

    def set_keyframe(self, image: np.ndarray, depth: np.ndarray, K: np.ndarray, exclude_mask=None) -> None:
        depth = np.asarray(depth, dtype=np.float32)
        if exclude_mask is not None:
            depth = np.where(np.asarray(exclude_mask, bool), np.float32(0), depth)
        self._kf = (image, depth, np.asarray(K, dtype=np.float64))

    def align(self, image, depth, T_kf_cur_init, exclude_mask=None, brightness_init=None) -> AlignResult:
        if self._kf is None:
            return failed_result(T_kf_cur_init, "no_keyframe", self.method)
        if depth is not None and exclude_mask is not None:
            depth = np.where(np.asarray(exclude_mask, bool), np.float32(0), np.asarray(depth, np.float32))
        kf_image, kf_depth, K = self._kf
        return open3d_align(kf_image, kf_depth, image, depth, K, T_kf_cur_init, self.cfg)


def make_aligner(cfg: AlignerConfig | None = None) -> DirectAligner | Open3DAligner:
    cfg = cfg or AlignerConfig()
    if cfg.method == "open3d":
        return Open3DAligner(cfg.open3d)
    return DirectAligner(cfg.direct)
