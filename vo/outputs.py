"""What a VO run writes in its output folder, and the helpers that write it atomically.

    DIR/config.yaml       the resolved VOConfig (depth.config.save_config)
    DIR/trajectory.txt    TUM, every tracked frame; appended live (an interrupted run leaves a valid
                          prefix), rewritten atomically with the optimised poses at the end
    DIR/keyframes.txt     TUM, the keyframes' optimised poses
    DIR/graph.json        keyframes (id, frame index, timestamp, reason, scale) and pose-graph edges
    DIR/mesh.ply, DIR/cloud.ply   the TSDF map (moving objects left out)
    DIR/metrics.json      frames, frames_tracked, frames_lost, fps, timings_ms, ate/rpe, map, ...
    DIR/trajectory.png    estimate vs ground truth (or the estimate alone)
    DIR/run.rrd           with --rerun save (any path the user gives)
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

TRAJECTORY = "trajectory.txt"
KEYFRAMES = "keyframes.txt"
GRAPH = "graph.json"
MESH = "mesh.ply"
CLOUD = "cloud.ply"
METRICS = "metrics.json"
CONFIG = "config.yaml"
PLOT = "trajectory.png"


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.generic):
        return _jsonable(x.item())
    if isinstance(x, Path):
        return str(x)
    if isinstance(x, float) and not math.isfinite(x):
        return None  # JSON has no NaN/Inf
    return x


def write_json(path: str | os.PathLike, data: dict) -> None:
    """Write JSON atomically (NaN/Inf become null)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(_jsonable(data), indent=2) + "\n")
    os.replace(tmp, path)


def peak_rss_mb() -> float | None:
    """Peak resident set size of this process (VmHWM, MiB), or None where /proc is missing."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024
    except OSError:
        pass
    return None


def ensure_out_dir(out_dir: str | os.PathLike) -> Path:
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{out}: exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    return out
