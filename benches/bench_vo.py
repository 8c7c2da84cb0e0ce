"""Speed and memory of the RGB-D VO loop against Open3D's RGB-D odometry, on the real 7-Scenes excerpt
at 320x256 (sensor depth registered to RGB), as ratios measured in the same run.

Prints, on the same frames at the same size, in alternating rounds (medians over rounds):
- scvo's full loop per frame: tracking, moving-object masks, pose graph (covisibility, loops) and
  live TSDF fusion of keyframes, no rerun logging; frames are read in the loop (``read_threads`` 0,
  ``--read-threads`` to change) and the reading time is left out, as it is for Open3D; the stage
  breakdown of the median round;
- Open3D's tensor RGB-D odometry alone (hybrid, 3 scales, the iteration counts and loss gates of
  ``vo.align.Open3DOdometryConfig``), frame to frame from an identity guess, chained: the time of
  building the current RGBD image and the odometry call, with OMP_WAIT_POLICY=ACTIVE and PASSIVE,
  the faster being the round's baseline;
- every run in a fresh process after a 30-frame warm-up run (Open3D imported before any timing);
- the ratio scvo / Open3D per round and its median, and both ATEs (SE(3) Umeyama, 0.02 s association);
- peak RSS of the full loop at 250 and 1000 frames, each in a fresh process. The excerpt has 500
  frames: the 1000-frame run plays it forward, backward and forward again (a continuous camera
  path; a temporary TUM-layout folder of symlinks, re-timed at 30 Hz, outside the repository).

    .venv/bin/python benches/bench_vo.py [--frames 500] [--rounds 3] [--only speed,memory]

The machine is shared: the load average is printed with each round; compare ratios, not ms.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

SHARED = Path(os.environ.get("SCVO_SHARED_DATA", REPO.parent / "shared" / "data"))
SEVEN = SHARED / "7scenes_redkitchen_0-499"
SIZE = (320, 256)


def pingpong_copy(src: Path, n: int, parent: Path) -> Path:
    """A TUM-layout folder playing ``src`` forward and backward for ``n`` frames (symlinked images,
    30 Hz timestamps, the ground truth reordered with them). Its name keeps the "7scenes" token so
    the same dataset rule (intrinsics, depth registration) applies."""
    dst = parent / "7scenes_redkitchen_pingpong"
    dst.mkdir()

    def rows(name):
        return [ln.split() for ln in (src / name).read_text().splitlines() if ln.strip() and not ln.startswith("#")]

    rgb, dep, gt = rows("rgb.txt"), rows("depth.txt"), rows("groundtruth.txt")
    m = len(rgb)
    order = [k % (2 * m - 2) for k in range(n)]
    order = [k if k < m else 2 * m - 2 - k for k in order]
    for name in ("cam.txt", "camera-intrinsics.txt"):
        (dst / name).write_text((src / name).read_text())
    for d in ("rgb", "depth"):
        (dst / d).symlink_to(src / d)
    ts = [f"{k / 30:.6f}" for k in range(n)]
    (dst / "rgb.txt").write_text("".join(f"{t} {rgb[j][1]}\n" for t, j in zip(ts, order)))
    (dst / "depth.txt").write_text("".join(f"{t} {dep[j][1]}\n" for t, j in zip(ts, order)))
    (dst / "groundtruth.txt").write_text("".join(f"{t} {' '.join(gt[j][1:])}\n" for t, j in zip(ts, order)))
    return dst


def run_scvo(seq, out: Path, read_threads: int | None = None) -> dict:
    """scvo's full loop (live fusion on, rerun off) on ``seq``: per-frame ms without reading, stages, ATE
    (``read_threads`` None: the configuration's default)."""
    from scvo_base.config import apply_overrides
    from vo.config import VOConfig
    from vo.pipeline import run_vo

    cfg = apply_overrides(VOConfig(depth="sensor", fusion=True), {"output.live_fusion": "on"})
    if read_threads is not None:
        cfg = apply_overrides(cfg, {"read_threads": read_threads})
    t = time.perf_counter()
    m = run_vo(seq, cfg, out, progress=False, rerun=("off", None), overwrite=True).metrics
    m["wall_total_s"] = time.perf_counter() - t
    n = m["frames"]
    per = dict(m["timings_ms"])
    read = per.pop("read", 0.0)
    m["bench_ms_per_frame"] = 1e3 * m["wall_s"]["loop"] / n - read
    m["bench_stages"] = per
    return m


def run_open3d(seq) -> dict:
    """Open3D's tensor RGB-D odometry frame to frame (identity guess), chained; ms per frame and ATE."""
    import open3d as o3d

    from sequences.evaluation import evaluate_trajectory
    from sequences.trajectory import Trajectory
    from vo.align.open3d_odometry import Open3DOdometryConfig, _rgbd
    from vo.align.pyramid import clean_depth

    c = Open3DOdometryConfig(method="hybrid")
    odo = o3d.t.pipelines.odometry
    intr = o3d.core.Tensor(np.asarray(seq.K, dtype=np.float64))
    criteria = [odo.OdometryConvergenceCriteria(int(k)) for k in reversed(c.iterations)]  # 3 scales, coarsest first
    params = odo.OdometryLossParams(c.depth_outlier_trunc, c.depth_huber_delta, c.intensity_huber_delta)
    init = o3d.core.Tensor(np.eye(4))
    T, prev, spent, failed = [np.eye(4)], None, 0.0, 0
    for f in seq:  # read in the loop, outside the timed part (as scvo with read_threads 0)
        t = time.perf_counter()
        cur = _rgbd(o3d, f.image, clean_depth(f.depth, c.depth_max))
        if prev is not None:
            try:
                r = odo.rgbd_odometry_multi_scale(cur, prev, intr, init, 1.0, c.depth_max, criteria, odo.Method.Hybrid, params)
                step = r.transformation.numpy().astype(np.float64)
            except RuntimeError:  # no correspondences at some level
                step, failed = np.eye(4), failed + 1
            T.append(T[-1] @ step)  # source = cur, target = prev: T_prev_cur
        spent += time.perf_counter() - t
        prev = cur
    ev = evaluate_trajectory(Trajectory(seq.timestamps[: len(T)], np.stack(T)), seq.ground_truth)
    return {"ms_per_frame": 1e3 * spent / len(T), "ate_m": ev.ate.rmse, "failed": failed, "frames": len(T)}


def speed_worker(who: str, frames: int, read_threads: int) -> dict:
    """One timed run in this (fresh) process, after a 30-frame warm-up run of the same code (first-call
    costs: Open3D's import, ~3 s, and its kernels' set-up are paid outside the timing, for both)."""
    import open3d  # noqa: F401  (imported before any timing: scvo imports it lazily at its first fusion)

    from sequences import open_sequence

    seq = open_sequence(SEVEN, size=SIZE, end=frames)
    with tempfile.TemporaryDirectory() as d:
        if who == "open3d":
            run_open3d(seq[:30])
            return run_open3d(seq)
        run_scvo(seq[:30], Path(d) / "warm", read_threads)
        m = run_scvo(seq, Path(d) / "run", read_threads)
    keep = ("bench_ms_per_frame", "bench_stages", "ate", "keyframes", "frames", "frames_lost", "timings", "wall_s")
    return {k: m[k] for k in keep}


def _in_subprocess(who: str, frames: int, read_threads: int, omp_wait_policy: str) -> dict:
    env = {**os.environ, "OMP_WAIT_POLICY": omp_wait_policy}
    out = subprocess.run(
        [sys.executable, __file__, "--speed-worker", who, "--frames", str(frames), "--read-threads", str(read_threads)],
        capture_output=True, text=True, check=True, cwd=REPO, env=env,
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


def bench_speed(frames: int, rounds: int, read_threads: int) -> None:
    import open3d as o3d
    import torch

    print(f"7-Scenes {SEVEN.name}: {frames} frames at {SIZE[0]}x{SIZE[1]}, sensor depth; {os.cpu_count()} CPUs, "
          f"torch threads {torch.get_num_threads()}, OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}, "
          f"Open3D {o3d.__version__}; {rounds} alternating rounds, each run in a fresh process after a warm-up; "
          f"scvo read_threads {read_threads}")
    # Open3D's OpenMP kernels are many short parallel regions: with OMP_WAIT_POLICY=PASSIVE (what scvo
    # sets for itself) its odometry measured 31.8-60.3 ms per frame, with ACTIVE 26.7-35.0. The baseline of a
    # round is the faster of the two; scvo runs as a user gets it (PASSIVE, set by the vo package).
    scvo, o3d_runs = [], []
    for k in range(rounds):
        order = ("open3d", "scvo") if k % 2 == 0 else ("scvo", "open3d")
        for who in order:
            load = os.getloadavg()[0]
            if who == "scvo":
                m = _in_subprocess("scvo", frames, read_threads, "PASSIVE")
                m["load"] = load
                scvo.append(m)
                print(f"  round {k + 1} scvo full loop             {m['bench_ms_per_frame']:7.1f} ms/frame  ATE "
                      f"{100 * m['ate']['rmse']:.2f} cm  ({m['keyframes']} keyframes, load {load:.1f})")
            else:
                runs = {pol: _in_subprocess("open3d", frames, read_threads, pol) for pol in ("ACTIVE", "PASSIVE")}
                for pol, r in runs.items():
                    print(f"  round {k + 1} Open3D odometry ({pol:7s})  {r['ms_per_frame']:7.1f} ms/frame  ATE "
                          f"{100 * r['ate_m']:.2f} cm  (load {load:.1f})")
                best = min(runs.values(), key=lambda r: r["ms_per_frame"])
                best["load"] = load
                o3d_runs.append(best)
    ratios = [s["bench_ms_per_frame"] / o["ms_per_frame"] for s, o in zip(scvo, o3d_runs)]
    med = int(np.argsort([s["bench_ms_per_frame"] for s in scvo])[len(scvo) // 2])
    ms = scvo[med]
    print(f"\nscvo full loop (tracking, masks, graph, live fusion; reading excluded): median "
          f"{np.median([s['bench_ms_per_frame'] for s in scvo]):.1f} ms/frame, ATE {100 * ms['ate']['rmse']:.2f} cm "
          f"(graph + loops, {ms['frames_lost']} frames lost)")
    print(f"Open3D RGB-D odometry alone (hybrid, 3 scales, frame to frame, chained; the faster wait policy): median "
          f"{np.median([o['ms_per_frame'] for o in o3d_runs]):.1f} ms/frame, ATE {100 * o3d_runs[0]['ate_m']:.2f} cm")
    print(f"ratio scvo / Open3D per round: {', '.join(f'{r:.2f}' for r in ratios)}; median {np.median(ratios):.2f}x")
    calls = ms["timings"]["per_call"]
    print(f"\nstage breakdown of the median scvo round ({ms['frames']} frames):")
    print(f"  {'stage':<20s} {'ms/frame':>9s} {'ms/call':>9s} {'calls':>6s}")
    for stage, v in sorted(ms["bench_stages"].items(), key=lambda kv: -kv[1]):
        print(f"  {stage:<20s} {v:9.2f} {calls[stage]['mean_ms']:9.2f} {calls[stage]['calls']:6d}")
    other = ms["bench_ms_per_frame"] - sum(ms["bench_stages"].values())
    if other > 0:
        print(f"  {'(loop, untimed)':<20s} {other:9.2f}")
    print(f"  end of run (final optimisation, re-fusion, outputs): {ms['wall_s']['finish']:.1f} s")


def bench_memory(counts=(250, 1000)) -> None:
    print("\npeak RSS of the full loop (fresh process each):")
    with tempfile.TemporaryDirectory() as tmp:
        long_seq = pingpong_copy(SEVEN, max(counts), Path(tmp)) if max(counts) > 500 else SEVEN
        for n in counts:
            with tempfile.TemporaryDirectory() as d:
                src = SEVEN if n <= 500 else long_seq
                out = subprocess.run(
                    [sys.executable, __file__, "--child", str(n), "--child-seq", str(src), "--child-out", d],
                    capture_output=True, text=True, check=True, cwd=REPO,
                ).stdout
                r = json.loads(out.strip().splitlines()[-1])
                how = "" if n <= 500 else " (excerpt forward, backward, forward)"
                print(f"  {n} frames{how}: peak RSS {r['peak_rss_mb']:.0f} MiB, {r['keyframes']} keyframes, "
                      f"{r['fps']:.1f} fps, wall {r['wall_total_s']:.0f} s")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=500)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--only", default="speed,memory")
    p.add_argument("--read-threads", type=int, default=0,
                   help="scvo's VOConfig.read_threads in the speed rounds (0: frames read in the loop, as Open3D's "
                        "are; a reading thread competes for the GIL and the cores with the loop)")
    p.add_argument("--speed-worker", choices=("scvo", "open3d"), help=argparse.SUPPRESS)
    p.add_argument("--child", type=int, help=argparse.SUPPRESS)
    p.add_argument("--child-seq", help=argparse.SUPPRESS)
    p.add_argument("--child-out", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.speed_worker:
        print(json.dumps(speed_worker(args.speed_worker, args.frames, args.read_threads)))
        return 0
    if args.child:
        from sequences import open_sequence

        m = run_scvo(open_sequence(args.child_seq, size=SIZE, end=args.child), Path(args.child_out))
        print(json.dumps({k: m[k] for k in ("peak_rss_mb", "keyframes", "fps", "frames")} | {"wall_total_s": m["wall_total_s"]}))
        return 0
    parts = args.only.split(",")
    if "speed" in parts:
        bench_speed(args.frames, args.rounds, args.read_threads)
    if "memory" in parts:
        bench_memory()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
