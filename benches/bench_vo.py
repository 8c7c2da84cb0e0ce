"""Speed and memory of the VO loop on the real 7-Scenes excerpt at 320x256 (sensor depth).

Prints per-stage ms per frame and the overall fps for
- tracking only: no fusion, no logging (the >= 15 fps target counts this);
- the full loop: live TSDF fusion of keyframes, rerun logging to an .rrd, final re-fusion;
and the peak RSS of the full loop over 250 vs 500 frames, each in a fresh subprocess (it must stay
flat: frames are never kept; keyframes keep small records and are re-read from the sequence).

    .venv/bin/python benches/bench_vo.py [--frames 500] [--only speed,memory]

Timings on the shared 2-core machine are noisy (the load average is printed with them).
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

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

SHARED = Path(os.environ.get("SCVO_SHARED_DATA", REPO.parent / "shared" / "data"))
SEVEN = SHARED / "7scenes_redkitchen_0-499"
SIZE = (320, 256)


def run_once(frames: int, full: bool, out: Path) -> dict:
    import vo  # noqa: F401
    from depth.config import apply_overrides
    from sequences import open_sequence
    from vo.config import VOConfig
    from vo.pipeline import run_vo

    seq = open_sequence(SEVEN, size=SIZE, end=frames)
    cfg = VOConfig(depth="sensor", fusion=full)
    if full:
        cfg = apply_overrides(cfg, {"output.live_fusion": "on"})
    rerun = ("save", str(out / "run.rrd")) if full else ("off", None)
    t = time.perf_counter()
    m = run_vo(seq, cfg, out, progress=False, rerun=rerun).metrics
    m["wall_total_s"] = time.perf_counter() - t
    return m


def print_speed(name: str, m: dict) -> None:
    per = m["timings_ms"]
    calls = m["timings"]["per_call"]
    print(f"\n{name}: {m['frames']} frames, {m['keyframes']} keyframes, ATE {100 * m['ate']['rmse']:.2f} cm")
    print(f"  {'stage':<20s} {'ms/frame':>9s} {'ms/call':>9s} {'calls':>6s}")
    for stage, ms in sorted(per.items(), key=lambda kv: -kv[1]):
        c = calls[stage]
        print(f"  {stage:<20s} {ms:9.2f} {c['mean_ms']:9.2f} {c['calls']:6d}")
    loop_ms = 1e3 * m["wall_s"]["loop"] / m["frames"]
    print(f"  loop wall time {loop_ms:.1f} ms/frame = {m['fps']:.1f} fps; tracking stages only "
          f"{1e3 / m['fps_tracking']:.1f} ms/frame = {m['fps_tracking']:.1f} fps; end of run {m['wall_s']['finish']:.1f} s")


def bench_speed(frames: int) -> None:
    with tempfile.TemporaryDirectory() as d:
        for name, full in (("tracking only (no fusion, no logging)", False), ("full loop (live fusion + rerun .rrd + final re-fusion)", True)):
            load = os.getloadavg()[0]
            m = run_once(frames, full, Path(d) / ("full" if full else "track"))
            print_speed(f"{name}, load average {load:.1f}", m)


def bench_memory(counts=(250, 500)) -> None:
    print("\npeak RSS of the full loop (fresh process each):")
    for n in counts:
        with tempfile.TemporaryDirectory() as d:
            out = subprocess.run(
                [sys.executable, __file__, "--child", str(n), "--child-out", d],
                capture_output=True, text=True, check=True, cwd=REPO,
            ).stdout
            r = json.loads(out.strip().splitlines()[-1])
            print(f"  {n} frames: peak RSS {r['peak_rss_mb']:.0f} MiB, {r['keyframes']} keyframes, "
                  f"{r['fps']:.1f} fps, wall {r['wall_total_s']:.0f} s")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=500)
    p.add_argument("--only", default="speed,memory")
    p.add_argument("--child", type=int, help=argparse.SUPPRESS)
    p.add_argument("--child-out", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        m = run_once(args.child, True, Path(args.child_out))
        print(json.dumps({k: m[k] for k in ("peak_rss_mb", "keyframes", "fps", "frames")} | {"wall_total_s": m["wall_total_s"]}))
        return 0
    parts = args.only.split(",")
    if "speed" in parts:
        bench_speed(args.frames)
    if "memory" in parts:
        bench_memory()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
