"""Reporting and evaluation of a finished run: keyframes.txt / graph.json, the metrics, ATE/RPE
against ground truth (as ``scvo eval`` computes them, from the trajectory file as written), map
accuracy on synthetic sequences, the trajectory plot, and the summary lines ``scvo run`` prints.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from sequences.trajectory import Trajectory, write_tum_trajectory
from vo import outputs
from vo.align.result import invert_se3
from vo.config import VOConfig
from vo.keyframes import Keyframe
from vo.state import RunStats


def write_keyframes_and_graph(
    out_dir: Path, name: str, keyframes: list[Keyframe], T_world_kf: dict, scales: dict, edges, use_sim3: bool
) -> None:
    """keyframes.txt (TUM, optimised keyframe poses) and graph.json (keyframes and edges)."""
    kf_traj = Trajectory(np.asarray([r.timestamp for r in keyframes]), np.stack([T_world_kf[r.kf_id] for r in keyframes]))
    with outputs.atomic_output(out_dir / outputs.KEYFRAMES) as tmp:
        write_tum_trajectory(tmp, kf_traj, header=f"scvo run {name}: keyframes (optimised)")
    outputs.write_json(
        out_dir / outputs.GRAPH,
        {
            "sim3": use_sim3,
            "keyframes": [
                {"id": r.kf_id, "frame": r.frame_index, "timestamp": r.timestamp, "reason": r.reason,
                 "median_depth": r.median_depth, "scale": scales[r.kf_id]}
                for r in keyframes
            ],
            "edges": [{"i": int(e[0]), "j": int(e[1]), "kind": e[2]} for e in edges],
        },
    )


def run_metrics(
    *,
    cfg: VOConfig,
    sequence,
    describe: dict,
    rerun: tuple[str, str | None],
    frames: int,
    stats: RunStats,
    keyframes: list[Keyframe],
    edges,
    fused_keyframes: int,
    timer,
    loop_s: float,
    loop_closure: bool,
    interrupted: bool,
) -> dict:
    """The run's metrics (before evaluation): mode, counts, speed, per-stage ms per frame."""
    n = frames
    tracking_s = timer.tracking_ms() / 1e3
    counts = {"odometry": 0, "covisibility": 0, "loop": 0}
    for e in edges:
        counts[e[2]] = counts.get(e[2], 0) + 1
    use_sim3 = cfg.graph.use_sim3
    mode, path = rerun
    return {
        "sequence": describe,
        "mode": {
            "depth": cfg.depth,
            "pose": cfg.pose,
            "aligner": cfg.align.method,
            "pose_graph": "sim3" if use_sim3 else ("se3" if cfg.edges.use_graph else "none (chained)"),
            "loop_closure": loop_closure,
            "masks": cfg.use_masks,
            "size": list(sequence.size),
            "rerun": mode if path is None else f"{mode} {path}",
        },
        "frames_total": len(sequence),
        "frames_tracked": n - stats.frames_lost,
        "frames_lost": stats.frames_lost,
        "posenet_fallbacks": stats.posenet_fallbacks,
        "lost_events": stats.lost_events[:100],
        "keyframes": len(keyframes),
        "keyframe_reasons": _count([r.reason for r in keyframes]),
        "edges": counts,
        "loop_closures": {"candidates": stats.loops.candidates, "accepted": stats.loops.accepted,
                          "rejected": stats.loops.rejected,
                          "not_consistent": stats.loops.not_consistent},
        "covisibility": {"tried": stats.covisibility.tried, "accepted": stats.covisibility.accepted},
        "fps": n / loop_s if loop_s > 0 else 0.0,
        "fps_tracking": n / tracking_s if tracking_s > 0 else 0.0,
        "wall_s": {"loop": loop_s, "finish": None, "total": None},
        "timings_ms": timer.summary(n)["per_frame"],
        "fused_keyframes": fused_keyframes,
        "mask_fraction_mean": float(np.mean(stats.mask_fractions)) if stats.mask_fractions else 0.0,
        "interrupted": bool(interrupted),
    }


def evaluate_run(
    out_dir: Path,
    sequence,
    traj: Trajectory,
    frame_indices: list[int],
    mesh,
    cfg: VOConfig,
    metrics: dict,
    describe: dict,
    timer,
) -> None:
    """ATE/RPE (from ``out_dir/trajectory.txt`` as written, what ``scvo eval`` reads), the plot,
    and map accuracy/completion against ``scene_static.ply`` when the sequence has one; added to
    ``metrics``."""
    gt = sequence.ground_truth
    alignment = None
    if gt is not None and len(traj) >= 3:
        from sequences.evaluation import evaluate_config
        from sequences.trajectory import read_tum_trajectory

        try:
            m = evaluate_config(
                read_tum_trajectory(out_dir / outputs.TRAJECTORY),
                gt,
                cfg.eval,
                est_name=str(out_dir / outputs.TRAJECTORY),
                gt_name=str(describe.get("ground_truth", {}).get("file") or "ground truth"),
            )
        except ValueError as exc:  # e.g. no pose matched: report, do not lose the run's outputs
            metrics["evaluation_error"] = str(exc)
        else:
            d = m.to_dict()
            metrics["ate"], metrics["rpe"], metrics["evaluation"] = d["ate"], d["rpe"], d
            alignment = m.alignment.matrix
            if cfg.output.plots:
                from sequences.plot import plot_trajectory_evaluation

                with outputs.atomic_output(out_dir / outputs.PLOT) as tmp:
                    plot_trajectory_evaluation(m, tmp)
    elif cfg.output.plots and len(traj) >= 2:
        from sequences.plot import plot_trajectories

        with outputs.atomic_output(out_dir / outputs.PLOT) as tmp:
            # Monocular poses carry the network's depth unit until a ground truth scales them.
            unit = "network units" if cfg.depth == "net" else "m"
            plot_trajectories(tmp, traj.timestamps, traj.positions, title=f"scvo run {sequence.name}", unit=unit)
    static = Path(sequence.path) / "scene_static.ply"
    if mesh is not None and cfg.output.map_eval and static.is_file() and len(mesh.triangles):
        registration = map_registration(sequence, traj, frame_indices, alignment, cfg.graph.use_sim3)
        if registration is not None:
            from vo.map_eval import evaluate_map

            T_gt_est, how = registration
            movers = Path(sequence.path) / "movers.ply"
            with timer.stage("map_eval"):
                mm = evaluate_map(
                    _transformed(mesh, T_gt_est),
                    static,
                    n_samples=cfg.output.map_eval_samples,
                    threshold=cfg.output.map_eval_threshold,
                    movers=movers if movers.is_file() else None,
                )
            metrics["map"] = {**mm.as_dict(), "registration": how}


def map_registration(sequence, traj: Trajectory, frame_indices: list[int], alignment, use_sim3: bool):
    """Map frame -> ground-truth frame, (T_gt_est, how) or None. SE(3): anchored at the first frame
    with ground truth (the estimate's world is its first camera, so this is exact there and drift
    shows as map error; Umeyama on a short, nearly straight path leaves the roll about it
    unconstrained). Sim(3): the trajectory's Umeyama alignment (the only source of the scale)."""
    if use_sim3:
        return None if alignment is None else (alignment, "Sim(3) Umeyama alignment of the trajectory")
    gt = sequence.gt_poses[np.asarray(frame_indices, dtype=np.int64)]
    ok = np.flatnonzero(np.isfinite(gt[:, 0, 0]))
    if not len(ok):
        return None
    i = int(ok[0])
    return gt[i] @ invert_se3(traj.T_world_cam[i]), f"SE(3): estimate anchored to the ground truth at frame {frame_indices[i]}"


def _transformed(mesh, T: np.ndarray):
    import copy

    out = copy.deepcopy(mesh)
    out.transform(np.asarray(T, dtype=np.float64))
    return out


def _count(items) -> dict:
    out: dict = {}
    for x in items:
        out[x] = out.get(x, 0) + 1
    return out


def stage_breakdown(timings_ms: dict[str, float]) -> str:
    """One line: each stage's wall time in ms per processed frame, costliest first (``metrics.json``
    ``timings_ms``; final optimisation, fusion and evaluation are spread over the frames too)."""
    from vo.timing import NON_TRACKING_STAGES

    items = sorted(timings_ms.items(), key=lambda kv: -kv[1])
    tracking = sum(v for k, v in timings_ms.items() if k not in NON_TRACKING_STAGES)
    parts = ", ".join(f"{k} {v:.1f}" for k, v in items)
    return f"ms per frame by stage: {parts} (tracking stages {tracking:.1f}, total {sum(timings_ms.values()):.1f})"


def finish_timing(metrics: dict, timer, frames: int, t_start: float) -> None:
    """Total wall time, per-stage timings and peak memory, added to ``metrics``."""
    metrics["wall_s"]["total"] = time.perf_counter() - t_start
    metrics["timings"] = timer.summary(frames)
    metrics["peak_rss_mb"] = outputs.peak_rss_mb()
