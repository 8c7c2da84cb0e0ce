"""Monocular trackers side by side, one checkpoint, the same frames (figures printed and written to
OUT/exp_mono.json).

Rows (all Sim(3) ATE against the sequence's ground truth, which only the evaluation reads):
  flow            scvo --depth net --pose flow (vo.mono.FlowTracker: flow + E / PnP, DepthNet scale)
  flow+refine     the same with the direct aligner as a refinement stage (--set mono.refine=true)
  both            scvo --depth net --pose both (today's default: PoseNet guess + direct alignment)
  posenet chain   PoseNet T_prev_cur multiplied frame to frame
  E unit steps    classical monocular VO: DIS+KLT flow frame to frame, essential matrix, every step
                  of length 1 (no scale information at all; Sim(3) alignment fixes one global scale)

    .venv/bin/python benches/exp_mono.py --seq ../shared/data/kitti07_0-159 --ckpt /work/runs/kitti_v1/last.ckpt \\
        --size 320x96 --name kitti07 [--start 0 --end 160] [--rows flow,both,posenet,unit] [--set key=value]

Timings (fps) are of the whole loop on the shared 2-core machine: noisy, compare within a run;
"cpu ms/frame" is this process's CPU time per frame (the whole run), less sensitive to the load.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from scvo_base.config import apply_overrides  # noqa: E402
from sequences import open_sequence  # noqa: E402
from sequences.evaluation import evaluate_trajectory  # noqa: E402
from sequences.trajectory import Trajectory  # noqa: E402
from vo.config import VOConfig  # noqa: E402
from vo.pipeline import run_vo  # noqa: E402
from benches.exp_vo import chained_trajectory as chained  # noqa: E402  (one chaining for both benches)


def _row(name: str, m: dict, wall: float, cpu: float | None = None) -> dict:
    mono = m.get("mono", {})
    row = {
        "name": name,
        "ate_rmse_m": m.get("ate", {}).get("rmse"),
        "rpe_trans_m": m.get("rpe", {}).get("trans_rmse"),
        "rpe_rot_deg": m.get("rpe", {}).get("rot_rmse_deg"),
        "matched": m.get("evaluation", {}).get("matched"),
        "frames": m["frames"],
        "tracked": m["frames_tracked"],
        "lost": m["frames_lost"],
        "keyframes": m["keyframes"],
        "fps": m["fps"],
        "models": mono.get("models"),
        "mask_fraction_mean": m.get("mask_fraction_mean"),
        "wall_s": wall,
        # CPU seconds of this process per frame (the whole run, final optimisation and fusion
        # included): on a loaded shared machine a better guide to speed than wall-clock fps
        "cpu_ms_per_frame": None if cpu is None else 1e3 * cpu / max(m["frames"], 1),
    }
    if "map" in m:
        row["map_mover_fraction"] = m["map"].get("mover_fraction")
        row["map_accuracy_mean_cm"] = m["map"].get("accuracy_mean_cm")
    return row


def unit_step_vo(seq) -> Trajectory:
    """DIS flow + KLT between consecutive frames, essential matrix, unit-length steps."""
    from vo.align.result import invert_se3
    from vo.mono.config import FlowConfig, MotionConfig
    from vo.mono.correspondences import FlowChain, refine_klt, sample_matches
    from vo.mono.motion import essential_motion

    fc, mc = FlowConfig(), MotionConfig()
    chain = FlowChain(fc)
    last = [np.eye(4)]

    def step(a, b):
        chain.reset(a.image)
        flow, valid, g = chain.peek(b.image)
        m = refine_klt(chain.kf_gray, g, sample_matches(flow, valid, None, fc), fc)
        e = essential_motion(m.pts_kf, m.pts_cur, a.K, mc) if len(m) >= fc.min_matches else None
        if e is None or e.parallax_px < 0.5:
            return last[0]  # constant velocity
        last[0] = invert_se3(e.T_cur_kf)  # T_prev_cur, |t| = 1
        return last[0]

    return chained(seq, step)


def _print(rows) -> None:
    print(f"  {'tracker':<16s} {'ATE':>9s} {'RPE t':>8s} {'RPE r':>7s} {'tracked':>9s} {'fps':>5s}  models / mask")
    for r in rows:
        ate = "n/a" if r.get("ate_rmse_m") is None else f"{r['ate_rmse_m']:.4f}"
        rt = "" if r.get("rpe_trans_m") is None else f"{r['rpe_trans_m']:.4f}"
        rr = "" if r.get("rpe_rot_deg") is None else f"{r['rpe_rot_deg']:.3f}"
        tr = f"{r.get('tracked', r.get('frames', ''))}/{r.get('frames', '')}"
        fps = "" if r.get("fps") is None else f"{r['fps']:.1f}"
        extra = ""
        if r.get("cpu_ms_per_frame") is not None:
            extra += f" cpu {r['cpu_ms_per_frame']:.0f} ms/frame"
        if r.get("models"):
            extra += f" {r['models']}"
        if r.get("mask_fraction_mean") is not None:
            extra += f" mask {100 * r['mask_fraction_mean']:.1f}%"
        if r.get("map_mover_fraction") is not None:
            extra += f" movers in map {100 * r['map_mover_fraction']:.2f}%"
        print(f"  {r['name']:<16s} {ate:>9s} {rt:>8s} {rr:>7s} {tr:>9s} {fps:>5s} {extra}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seq", required=True)
    p.add_argument("--ckpt", required=True)
    p.add_argument("--size", required=True, help="processing size WxH")
    p.add_argument("--name", default=None)
    p.add_argument("--start", type=int, default=None)
    p.add_argument("--end", type=int, default=None)
    p.add_argument("--rows", default="flow,both,posenet,unit", help="comma list of flow, flow+refine, both, posenet, unit")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE", help="VOConfig override for the scvo rows")
    p.add_argument("--fusion", action="store_true", help="fuse the map (synthetic: movers' share of the map)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--backend", default="torch", help="DepthPredictor backend: torch, onnxruntime, openvino")
    p.add_argument("--precision", default="float32", help="float32, or int8 (openvino; calibrated on the run's frames)")
    p.add_argument("--out", default="/tmp/exp_mono")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args()

    import yaml

    from vo.run_loop import build_predictor

    w, h = (int(v) for v in args.size.lower().split("x"))
    name = args.name or Path(args.seq).name
    out = Path(args.out) / name
    out.mkdir(parents=True, exist_ok=True)
    sel = {k: v for k, v in (("start", args.start), ("end", args.end)) if v is not None}
    seq = open_sequence(args.seq, size=(w, h), load_depth=False, **sel)
    net_cfg = apply_overrides(VOConfig(), {"net.checkpoint": str(args.ckpt), "net.device": "cpu", "net.threads": args.threads,
                                           "net.backend": args.backend, "net.precision": args.precision})
    predictor = build_predictor(apply_overrides(net_cfg, {"depth": "net", "pose": "flow"}), seq)
    sets = {}
    for s in args.sets:
        k, _, v = s.partition("=")
        sets[k] = yaml.safe_load(v)
    print(f"{name}: {len(seq)} frames {sel or ''} at {w}x{h}, checkpoint {args.ckpt} "
          f"(model {predictor.size[0]}x{predictor.size[1]}, {args.backend} {args.precision}); Sim(3) ATE/RPE (m, deg), 1-frame RPE")
    rows = []
    for row in args.rows.split(","):
        row = row.strip()
        t, c = time.perf_counter(), time.process_time()
        if row in ("flow", "flow+refine", "both"):
            ov = {"net.checkpoint": str(args.ckpt), "fusion": bool(args.fusion), **sets}
            ov["pose"] = "both" if row == "both" else "flow"
            if row == "flow+refine":
                ov["mono.refine"] = True
            cfg = apply_overrides(VOConfig(depth="net", size=(w, h)), ov)
            # --set keys count as the user's even when equal to a default (mode defaults fill only the rest)
            m = run_vo(seq, cfg, out / row.replace("+", "_"), predictor=predictor, progress=not args.quiet,
                       user_set=[*sets, *ov]).metrics
            rows.append(_row(row, m, time.perf_counter() - t, time.process_time() - c))
        elif row == "posenet":
            traj = chained(seq, lambda a, b: predictor.predict_pose(b.image, a.image))
            ev = evaluate_trajectory(traj, seq.ground_truth, align="sim3")
            rows.append({"name": "posenet chain", "ate_rmse_m": ev.ate.rmse, "rpe_trans_m": ev.rpe_trans.rmse,
                         "rpe_rot_deg": ev.rpe_rot_deg.rmse, "frames": len(traj), "matched": ev.matched,
                         "fps": len(traj) / (time.perf_counter() - t)})
        elif row == "unit":
            traj = unit_step_vo(seq)
            ev = evaluate_trajectory(traj, seq.ground_truth, align="sim3")
            rows.append({"name": "E unit steps", "ate_rmse_m": ev.ate.rmse, "rpe_trans_m": ev.rpe_trans.rmse,
                         "rpe_rot_deg": ev.rpe_rot_deg.rmse, "frames": len(traj), "matched": ev.matched,
                         "fps": len(traj) / (time.perf_counter() - t)})
        else:
            raise SystemExit(f"exp_mono: unknown row {row!r}")
        _print(rows[-1:])
    print("\nsummary")
    _print(rows)
    print(f"(load average {os.getloadavg()[0]:.1f})")
    res_file = Path(args.out) / "exp_mono.json"
    res = json.loads(res_file.read_text()) if res_file.is_file() else {}
    res[name] = {"seq": args.seq, "ckpt": args.ckpt, "size": args.size, "selection": sel, "sets": sets, "rows": rows}
    res_file.write_text(json.dumps(res, indent=2, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
