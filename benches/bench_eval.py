"""Time `evaluate_trajectory` on a 10,000-pose estimate (and, as a baseline, evo on the same input).

    .venv/bin/python benches/bench_eval.py [--poses 10000] [--repeats 5] [--no-evo]

The estimate is a smooth 30 Hz hand-held-like path with noise and drift; the ground truth is the
clean path sampled at 100 Hz (so association is by timestamp, as for TUM). Prints best-of-N wall
times. evo (GPL) is only a test/bench dependency.
"""

from __future__ import annotations

import argparse
import copy
import time

import numpy as np
from scipy.spatial.transform import Rotation

from sequences.evaluation import evaluate_trajectory
from sequences.trajectory import Trajectory


def smooth_path(t: np.ndarray) -> np.ndarray:
    T = np.tile(np.eye(4), (len(t), 1, 1))
    T[:, :3, 3] = np.stack([2 * np.sin(0.05 * t), np.cos(0.07 * t), 0.3 * np.sin(0.11 * t)], axis=1)
    rv = np.stack([0.2 * np.sin(0.3 * t), 0.5 * np.sin(0.05 * t), 0.1 * np.cos(0.2 * t)], axis=1)
    T[:, :3, :3] = Rotation.from_rotvec(rv).as_matrix()
    return T


def make_pair(n_est: int, rng) -> tuple[Trajectory, Trajectory]:
    t_est = np.arange(n_est) / 30.0 + rng.uniform(-0.003, 0.003, n_est)
    t_gt = np.arange(0, t_est[-1] + 0.1, 0.01)
    est_T = smooth_path(t_est)
    est_T[:, :3, 3] += rng.normal(size=(n_est, 3)) * 0.01 + np.linspace(0, 1, n_est)[:, None] * [0.3, -0.2, 0.1]
    est_T[:, :3, :3] = est_T[:, :3, :3] @ Rotation.from_rotvec(rng.normal(size=(n_est, 3)) * 0.005).as_matrix()
    return Trajectory(t_est, est_T), Trajectory(t_gt, smooth_path(t_gt))


def best_of(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def evo_eval(est: Trajectory, gt: Trajectory, with_scale: bool) -> float:
    from evo.core import metrics, sync
    from evo.core.trajectory import PoseTrajectory3D

    def to_evo(tr: Trajectory) -> PoseTrajectory3D:
        q = tr.quaternions_xyzw
        return PoseTrajectory3D(tr.positions, np.roll(q, 1, axis=1), tr.timestamps)

    ref, e = sync.associate_trajectories(to_evo(gt), to_evo(est), max_diff=0.02)
    e = copy.deepcopy(e)
    e.align(ref, correct_scale=with_scale)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, e))
    for rel in (metrics.PoseRelation.translation_part, metrics.PoseRelation.rotation_angle_deg):
        r = metrics.RPE(rel, 1, metrics.Unit.frames)
        r.process_data((ref, e))
    return ape.get_statistic(metrics.StatisticsType.rmse)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-evo", action="store_true", help="skip the evo baseline")
    args = ap.parse_args()
    est, gt = make_pair(args.poses, np.random.default_rng(0))
    print(f"estimate {len(est)} poses at 30 Hz, ground truth {len(gt)} poses at 100 Hz, max_diff 0.02 s")
    for align in ("se3", "sim3"):
        m = evaluate_trajectory(est, gt, align=align, max_diff=0.02)
        s = best_of(lambda: evaluate_trajectory(est, gt, align=align, max_diff=0.02), args.repeats)
        s_sec = best_of(lambda: evaluate_trajectory(est, gt, align=align, max_diff=0.02, rpe_unit="seconds"), args.repeats)
        line = (f"{align}: evaluate_trajectory {s * 1e3:7.1f} ms (RPE 1 frame), {s_sec * 1e3:7.1f} ms (RPE 1 s, all pairs)"
                f"   matched {m.matched}, ATE rmse {m.ate.rmse:.4f} m")
        if not args.no_evo:
            s_evo = best_of(lambda: evo_eval(est, gt, align == "sim3"), max(1, args.repeats // 2))
            ref = evo_eval(est, gt, align == "sim3")
            line += f"   | evo {s_evo * 1e3:7.1f} ms ({s_evo / s:.0f}x), ATE rmse diff {abs(ref - m.ate.rmse):.1e}"
        print(line)


if __name__ == "__main__":
    main()
