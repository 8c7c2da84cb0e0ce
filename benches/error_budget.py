"""Where a run's trajectory error lives: the keyframe chain with one part of each keyframe edge
replaced by ground truth at a time (rotation, translation direction, step length).

    .venv/bin/python benches/error_budget.py RUN_DIR GROUNDTRUTH.txt

RUN_DIR is an `scvo run` folder (keyframes.txt). Each edge T_kf_i -> T_kf_i+1 of the estimate is
rebuilt with its rotation (R), its translation's direction (dir) and/or its length (len) taken from
the ground truth (lengths after one global scale, the median length ratio), the chain recomposed
and its Sim(3) ATE RMSE printed. Ground truth is read here only, to evaluate; a row far below "none"
names the part to improve (KITTI 07 with a weak checkpoint: len; 7-Scenes: dir and len).
"""

from __future__ import annotations

import argparse
import sys
from itertools import combinations
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sequences.evaluation import align_trajectory, associate, ate  # noqa: E402
from sequences.trajectory import Trajectory, read_trajectory  # noqa: E402

PARTS = ("R", "dir", "len")


def edges(T: np.ndarray) -> np.ndarray:
    return np.linalg.inv(T[:-1]) @ T[1:]


def rebuilt(est_edges: np.ndarray, gt_edges: np.ndarray, scale: float, parts: tuple[str, ...]) -> np.ndarray:
    out = [np.eye(4)]
    for e, g in zip(est_edges, gt_edges):
        r = e.copy()
        r[:3, 3] *= scale
        length = np.linalg.norm(g[:3, 3]) if "len" in parts else np.linalg.norm(r[:3, 3])
        direction = g[:3, 3] if "dir" in parts else r[:3, 3]
        if "R" in parts:
            r[:3, :3] = g[:3, :3]
        r[:3, 3] = direction / max(np.linalg.norm(direction), 1e-12) * length
        out.append(out[-1] @ r)
    return np.array(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir")
    ap.add_argument("groundtruth")
    ap.add_argument("--max-diff", type=float, default=0.02)
    args = ap.parse_args(argv)
    est = read_trajectory(Path(args.run_dir) / "keyframes.txt")
    gt = read_trajectory(args.groundtruth)
    ie, ig = associate(est, gt, args.max_diff)
    E, G, ts = est.T_world_cam[ie], gt.T_world_cam[ig], est.timestamps[ie]
    ee, ge = edges(E), edges(G)
    scale = float(np.median(np.linalg.norm(ge[:, :3, 3], axis=1) / np.maximum(np.linalg.norm(ee[:, :3, 3], axis=1), 1e-12)))
    ref = Trajectory(ts, G)
    print(f"{len(E)} keyframes matched; keyframe-chain Sim(3) ATE RMSE with ground truth for:")
    for k in range(len(PARTS) + 1):
        for parts in combinations(PARTS, k):
            aligned, _ = align_trajectory(Trajectory(ts, rebuilt(ee, ge, scale, parts)), ref, "sim3")
            print(f"  {'+'.join(parts) or 'none':12s} {np.sqrt(np.mean(ate(aligned, ref) ** 2)):.4f} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
