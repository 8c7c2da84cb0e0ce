"""The TSDF map of a run: live fusion during the loop, final re-fusion of a finished run.

- ``fuse_keyframes(keyframes, T_world_kf, scales, K, load, cfg)``: the final map, callable on its
  own once a run is done (as Open3D's reconstruction stages are): every (or every N-th) keyframe
  integrated with its final pose, its Sim(3) scale and its mover mask. A TSDF cannot un-integrate
  and poses move after loop closures, so the final map is rebuilt rather than kept from the live
  one. ``load(kf_id) -> (image, depth)`` gives a keyframe's pixels (``KeyframeStore.load``
  re-reads them from the sequence so memory stays flat).
- ``write_map``: mesh.ply / cloud.ply (``vo.outputs``).
- ``LiveMap``: keyframes integrated a few keyframes after their creation (their poses have
  settled by then), for rerun's live view and for an interrupted run.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from vo import outputs
from vo.config import OutputConfig
from vo.fusion import FusionConfig, TsdfFusion
from vo.keyframes import Keyframe


def fuse_keyframes(
    keyframes: Sequence[Keyframe],
    T_world_kf: dict[int, np.ndarray],
    scales: dict[int, float],
    K: np.ndarray,
    load: Callable[[int], tuple[np.ndarray, np.ndarray]],
    cfg: FusionConfig,
    every: int = 1,
    progress: bool = False,
) -> tuple[object, TsdfFusion, int]:
    """(mesh, the TsdfFusion, keyframes fused) from keyframes with their final poses and scales.
    ``every``: fuse every N-th keyframe."""
    from tqdm import tqdm

    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)  # no per-file colour-clamp warnings
    fusion = TsdfFusion(cfg)
    chosen = list(keyframes)[:: max(int(every), 1)]
    for rec in tqdm(chosen, desc="fusion", unit="kf", disable=not progress, leave=False):
        image, depth = load(rec.kf_id)
        fusion.integrate(image, depth * scales[rec.kf_id], K, T_world_kf[rec.kf_id], rec.mask())
    return fusion.extract_mesh(), fusion, len(chosen)


def write_map(out_dir: str | Path, mesh, fusion: TsdfFusion, cfg: OutputConfig) -> None:
    """mesh.ply and cloud.ply as ``cfg`` asks, each complete or absent (``outputs.atomic_output``)."""
    import open3d as o3d

    out_dir = Path(out_dir)
    if cfg.write_mesh:
        with outputs.atomic_output(out_dir / outputs.MESH, quiet_native=True) as tmp:
            if not (o3d.io.write_triangle_mesh(str(tmp), mesh) and outputs.ply_complete(tmp)):
                raise outputs.OutputWriteError(f"{out_dir / outputs.MESH}: could not be written{_why(out_dir)}")
    if cfg.write_cloud:
        with outputs.atomic_output(out_dir / outputs.CLOUD, quiet_native=True) as tmp:
            try:
                fusion.save(None, tmp)
                ok = outputs.ply_complete(tmp)
            except OSError:
                ok = False
            if not ok:
                raise outputs.OutputWriteError(f"{out_dir / outputs.CLOUD}: could not be written{_why(out_dir)}")


def _why(folder: Path) -> str:
    """Open3D's writers only say "failed": name a full disk when it is one."""
    import shutil

    try:
        return " (no space left on device)" if shutil.disk_usage(folder).free < 1 << 20 else ""
    except OSError:
        return ""


class LiveMap:
    """Keyframes fused ``delay`` keyframes after their creation, the mesh logged to rerun."""

    def __init__(self, cfg: FusionConfig, delay: int, timer, logger):
        self.fusion = TsdfFusion(cfg)
        self.delay = int(delay)
        self.timer = timer
        self.logger = logger
        self._pending: deque[int] = deque()

    def keyframe_added(self, kf_id: int, keyframes) -> None:
        """``keyframes``: the run's ``vo.keyframing.KeyframeGraph`` (store, poses, intrinsics)."""
        self._pending.append(kf_id)
        while len(self._pending) > self.delay:
            self._integrate(self._pending.popleft(), keyframes)

    def _integrate(self, kf_id: int, keyframes) -> None:
        with self.timer.stage("fusion"):
            image, depth = keyframes.store.load(kf_id)
            rec = keyframes.store.records[kf_id]
            s = keyframes.scale(kf_id)
            self.fusion.integrate(image, depth * s, keyframes.K, keyframes.T_world(kf_id), rec.mask())
        if self.logger.map_due(len(keyframes.store)):
            with self.timer.stage("logging"):
                self.logger.log_map(self.fusion.extract_mesh())
