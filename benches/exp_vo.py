"""Experiments that show the VO loop works (figures printed, also written to OUT/exp_vo.json).

1. synth   synthetic dynamic sequence (default 300 frames 320x240, 3 people walking), --depth sensor:
           ATE (SE(3)) and the fused map with vs without the moving-object masks: accuracy and
           completion against the generator's static scene (cm), and how much of the movers'
           geometry ends up in the map (vo.map_eval).
2. 7scenes the real 7-Scenes excerpt (500 frames, 320x256, depth registered to RGB), --depth sensor:
           ATE of scvo (pose graph), scvo without the pose graph (chained keyframes), and Open3D's
           RGB-D odometry chained frame to frame on the same frames (the baseline), Open3D's dense
           SLAM model (frame-to-model tracking against the raycast TSDF, KinectFusion-style); the
           direct aligner chained frame to frame for context.
3. mono    monocular --depth net with a checkpoint on 7-Scenes and/or KITTI 07: Sim(3) ATE of scvo
           (--pose flow, both, align, posenet) against PoseNet-only chaining (PoseNet T_prev_cur
           multiplied frame to frame); benches/exp_mono.py has the flow tracker's full comparison.

    .venv/bin/python benches/exp_vo.py --only synth,7scenes
    .venv/bin/python benches/exp_vo.py --only mono --ckpt-7scenes runs/7s/best.ckpt --mono-size-7scenes 160x128 \\
        --ckpt-kitti runs/kitti/best.ckpt --mono-size-kitti 320x96 --mono synth::data/synth_s10::runs/v3/best.ckpt::192x144

All ATEs: Umeyama alignment on positions, association within 0.02 s, every frame matched (stated
per row). Timings on the shared 2-core machine are noisy.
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

import vo  # noqa: E402,F401
from scvo_base.config import apply_overrides  # noqa: E402
from sequences import open_sequence  # noqa: E402
from sequences.evaluation import evaluate_trajectory  # noqa: E402
from sequences.trajectory import Trajectory  # noqa: E402
from vo.config import VOConfig  # noqa: E402
from vo.pipeline import run_vo  # noqa: E402

SHARED = Path(os.environ.get("SCVO_SHARED_DATA", REPO.parent / "shared" / "data"))
SEVEN = SHARED / "7scenes_redkitchen_0-499"
KITTI = SHARED / "kitti07_0-159"


def _row(name: str, m: dict) -> dict:
    ev = m.get("evaluation", {})
    return {
        "name": name,
        "ate_rmse_m": m.get("ate", {}).get("rmse"),
        "ate_median_m": m.get("ate", {}).get("median"),
        "align": ev.get("align"),
        "matched": ev.get("matched"),
        "frames": m["frames"],
        "lost": m["frames_lost"],
        "keyframes": m["keyframes"],
        "edges": m["edges"],
        "fps": m["fps"],
        "fps_tracking": m["fps_tracking"],
    }


def _print_rows(rows: list[dict]) -> None:
    for r in rows:
        ate = "n/a" if r["ate_rmse_m"] is None else f"{100 * r['ate_rmse_m']:.2f} cm"
        extra = ""
        if "keyframes" in r:
            extra = f"  kf {r['keyframes']}, edges {r['edges']}, lost {r['lost']}, {r['fps']:.1f} fps"
        elif "ms_per_frame" in r:
            extra = f"  {r['ms_per_frame']:.1f} ms/frame"
        print(f"  {r['name']:<44s} ATE RMSE {ate} ({r['align']}, {r['matched']} poses matched){extra}")


def chained_trajectory(seq, step) -> Trajectory:
    """T_world_cam by multiplying step(prev_frame, frame) -> T_prev_cur from the first frame."""
    T, prev = [np.eye(4)], None
    for f in seq:
        if prev is not None:
            T.append(T[-1] @ step(prev, f))
        prev = f
    return Trajectory(seq.timestamps[: len(T)], np.stack(T))


def open3d_frame_to_model(seq, voxel_size: float = 0.0117, depth_max: float = 4.0) -> tuple[Trajectory, float]:
    """Open3D's dense RGB-D SLAM model (KinectFusion-style): every frame tracked point-to-plane against
    the TSDF raycast at the previous pose, then integrated; (trajectory, ms per frame).

    The classical frame-to-model baseline (open3d.t.pipelines.slam.Model, CPU). Its settings follow
    Open3D's dense SLAM example (block resolution 16, truncation 8 voxels, depth difference 0.07);
    the voxel (0.0117 m, 6 m / 512) was the better of 0.0058 and 0.0117 on frames 0-249."""
    import open3d as o3d

    from vo.align.pyramid import clean_depth

    slam = o3d.t.pipelines.slam
    dev = o3d.core.Device("CPU:0")
    K = o3d.core.Tensor(np.asarray(seq.K, dtype=np.float64))
    T = np.eye(4)
    model = slam.Model(voxel_size, 16, 40000, o3d.core.Tensor(T), dev)
    poses, frame, raycast, spent = [], None, None, 0.0
    verbosity = o3d.utility.get_verbosity_level()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)  # its raycast logs every range reallocation
    try:
        for i, f in enumerate(seq):
            depth_m = clean_depth(f.depth, depth_max).astype(np.float32)
            color = np.ascontiguousarray(f.image.astype(np.float32) / 255.0)
            t = time.perf_counter()
            if frame is None:
                frame = slam.Frame(depth_m.shape[0], depth_m.shape[1], K, dev)
                raycast = slam.Frame(depth_m.shape[0], depth_m.shape[1], K, dev)
            frame.set_data_from_image("depth", o3d.t.geometry.Image(o3d.core.Tensor(depth_m)))
            frame.set_data_from_image("color", o3d.t.geometry.Image(o3d.core.Tensor(color)))
            if i > 0:
                r = model.track_frame_to_model(frame, raycast, 1.0, depth_max, 0.07)
                T = T @ r.transformation.cpu().numpy()  # T_world_prev @ T_prev_cur
            poses.append(T.copy())
            model.update_frame_pose(i, o3d.core.Tensor(T))
            model.integrate(frame, 1.0, depth_max, 8.0)
            model.synthesize_model_frame(raycast, 1.0, 0.1, depth_max, 8.0, False)
            spent += time.perf_counter() - t
    finally:
        o3d.utility.set_verbosity_level(verbosity)
    return Trajectory(seq.timestamps[: len(poses)], np.stack(poses)), 1e3 * spent / len(poses)


# --- 1. synthetic --------------------------------------------------------------------------------


def exp_synth(args, out: Path) -> dict:
    from sequences.synth import SynthConfig, generate_sequence

    w, h = (int(v) for v in args.synth_size.lower().split("x"))
    scfg = SynthConfig(frames=args.synth_frames, width=w, height=h, movers=args.synth_movers, seed=args.synth_seed)
    seq_dir = Path(args.synth_dir) if args.synth_dir else out / "synth_seq"
    if not (seq_dir / "sequence.yaml").is_file():
        t = time.perf_counter()
        generate_sequence(seq_dir, scfg, overwrite=True, progress=True)
        print(f"generated {seq_dir} in {time.perf_counter() - t:.0f} s")
    seq = open_sequence(seq_dir)
    gt_mask = float(np.mean([seq[i].mask.mean() for i in range(0, len(seq), 10)]))
    print(f"\n[1] synthetic dynamic sequence {seq_dir}: {len(seq)} frames {seq.size[0]}x{seq.size[1]}, "
          f"{scfg.movers} movers covering {100 * gt_mask:.1f} % of the image on average; --depth sensor")
    res = {}
    for name, masks in (("with masks", True), ("without masks", False)):
        cfg = VOConfig(depth="sensor", size=seq.size, use_masks=masks)
        m = run_vo(seq, cfg, out / f"synth_{'masks' if masks else 'nomasks'}", progress=not args.quiet, overwrite=True).metrics
        res[name] = {**_row(name, m), "map": m.get("map"), "mask_fraction_mean": m["mask_fraction_mean"]}
    print(f"  {'':16s} {'ATE RMSE':>9s} {'acc mean':>9s} {'acc med':>8s} {'comp mean':>9s} {'comp med':>9s} "
          f"{'P@5cm':>6s} {'R@5cm':>6s} {'movers in map':>14s} {'mover cover':>11s} {'mask':>6s}")
    for name, r in res.items():
        mm = r["map"]
        print(f"  {name:16s} {100 * r['ate_rmse_m']:7.2f}cm {mm['accuracy_mean_cm']:7.2f}cm {mm['accuracy_median_cm']:6.2f}cm "
              f"{mm['completion_mean_cm']:7.2f}cm {mm['completion_median_cm']:7.2f}cm {mm['precision']:6.3f} {mm['recall']:6.3f} "
              f"{100 * mm['mover_fraction']:12.2f} % {100 * mm['mover_coverage']:9.1f} % {100 * r['mask_fraction_mean']:5.1f}%")
    print("  (acc: map -> static scene; comp: static scene -> map; movers in map: share of map samples on the "
          "movers' swept surface; mover cover: share of that surface the map covers; mask: mean masked share of a frame)")
    return res


# --- 2. 7-Scenes -----------------------------------------------------------------------------------


def exp_7scenes(args, out: Path) -> dict:
    from vo.align import AlignConfig, Open3DOdometryConfig, align_prepared, open3d_align, prepare_frame, prepare_reference

    size = (320, 256)
    seq = open_sequence(SEVEN, size=size, end=args.seven_frames)
    gt = seq.ground_truth
    print(f"\n[2] 7-Scenes {SEVEN.name}: {len(seq)} frames at {size[0]}x{size[1]}, sensor depth registered to RGB; "
          "ATE SE(3), 0.02 s association")
    rows = []
    variants = [
        ("scvo (pose graph, loops)", {}),
        ("scvo (pose graph, no loops)", {"edges.loop_closure": False}),
        ("scvo (no pose graph: chained keyframes)", {"edges.use_graph": False}),
        ("scvo with the Open3D aligner", {"align.method": "open3d"}),
    ]
    for name, ov in variants:
        cfg = apply_overrides(VOConfig(depth="sensor", fusion=False), ov)
        m = run_vo(seq, cfg, out / ("7s_" + name.split("(")[-1].strip(")").replace(" ", "_").replace(":", "").replace(",", "")),
                   progress=not args.quiet, overwrite=True).metrics
        rows.append(_row(name, m))
    acfg, ocfg = AlignConfig(), Open3DOdometryConfig()

    def o3d_step(a, b):
        r = open3d_align(a.image, a.depth, b.image, b.depth, a.K, np.eye(4), ocfg)
        return r.T_kf_cur

    t = time.perf_counter()
    base = evaluate_trajectory(chained_trajectory(seq, o3d_step), gt)
    rows.append({"name": "Open3D RGB-D odometry, frame to frame (baseline)", "ate_rmse_m": base.ate.rmse,
                 "align": base.align, "matched": base.matched, "wall_s": time.perf_counter() - t})
    f2m, ms = open3d_frame_to_model(seq)
    f2m_ev = evaluate_trajectory(f2m, gt)
    rows.append({"name": "Open3D dense SLAM, frame to model", "ate_rmse_m": f2m_ev.ate.rmse, "align": f2m_ev.align,
                 "matched": f2m_ev.matched, "ms_per_frame": ms})
    vel = [np.eye(4)]

    def direct_step(a, b):
        r = align_prepared(prepare_reference(a.image, a.depth, a.K, acfg), prepare_frame(b.image, b.depth, a.K, acfg), vel[0], acfg)
        if r.success:
            vel[0] = r.T_kf_cur
        return r.T_kf_cur

    d = evaluate_trajectory(chained_trajectory(seq, direct_step), gt)
    rows.append({"name": "direct aligner, frame to frame", "ate_rmse_m": d.ate.rmse, "align": d.align, "matched": d.matched})
    _print_rows(rows)
    return {"rows": rows}


# --- 3. monocular ----------------------------------------------------------------------------------


def exp_mono(args, out: Path) -> dict:
    from depth.predictor import DepthPredictor

    res = {}
    specs = [
        ("7scenes", SEVEN, args.ckpt_7scenes, args.mono_size_7scenes, {}),
        ("kitti07", KITTI, args.ckpt_kitti, args.mono_size_kitti, {}),
    ]
    for spec in args.mono:  # NAME::SEQ::CKPT::WxH
        try:
            name, seq_path, ckpt, size = spec.split("::")
        except ValueError:
            raise SystemExit(f"--mono expects NAME::SEQ::CKPT::WxH, got {spec!r}") from None
        specs.append((name, Path(seq_path), ckpt, size, {}))
    for name, path, ckpt, size, extra in specs:
        if not ckpt:
            print(f"\n[3] monocular {name}: no checkpoint given, skipped")
            continue
        w, h = (int(v) for v in size.lower().split("x"))
        seq = open_sequence(path, size=(w, h), load_depth=False)
        predictor = DepthPredictor(ckpt, device="cpu")
        print(f"\n[3] monocular {name}: {len(seq)} frames at {w}x{h}, checkpoint {ckpt} "
              f"(model {predictor.size[0]}x{predictor.size[1]}); ATE Sim(3), 0.02 s association")
        rows = []
        for label, ov in (
            ("scvo --depth net --pose flow (flow + E/PnP, DepthNet scale; the default)", {"pose": "flow"}),
            ("scvo --depth net --pose both (PoseNet + alignment, Sim(3) graph)", {"pose": "both"}),
            ("scvo --depth net --pose align (constant velocity + alignment)", {"pose": "align"}),
            ("scvo --depth net --pose posenet (keyframe graph over PoseNet)", {"pose": "posenet"}),
        ):
            cfg = apply_overrides(VOConfig(depth="net", size=(w, h)), {"net.checkpoint": str(ckpt), **ov, **extra})
            m = run_vo(seq, cfg, out / f"mono_{name}_{cfg.pose}", predictor=predictor, progress=not args.quiet,
                       overwrite=True).metrics
            rows.append(_row(label, m))

        def pn_step(a, b):
            return predictor.predict_pose(b.image, a.image)  # T_ref_tgt = T_prev_cur

        pn = evaluate_trajectory(chained_trajectory(seq, pn_step), seq.ground_truth, align="sim3")
        rows.append({"name": "PoseNet only, chained frame to frame", "ate_rmse_m": pn.ate.rmse, "align": pn.align,
                     "matched": pn.matched})
        _print_rows(rows)
        res[name] = rows
    return res


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--only", default="synth,7scenes,mono", help="comma list of synth, 7scenes, mono")
    p.add_argument("--out", default="/work/runs/J/exp", help="where runs and exp_vo.json go")
    p.add_argument("--synth-dir", help="reuse a synthetic sequence (else OUT/synth_seq is generated once)")
    p.add_argument("--synth-frames", type=int, default=300)
    p.add_argument("--synth-size", default="320x240")
    p.add_argument("--synth-movers", type=int, default=3)
    p.add_argument("--synth-seed", type=int, default=0)
    p.add_argument("--seven-frames", type=int, default=500)
    p.add_argument("--ckpt-7scenes")
    p.add_argument("--mono-size-7scenes", default="160x128")
    p.add_argument("--ckpt-kitti")
    p.add_argument("--mono-size-kitti", default="320x96")
    p.add_argument("--mono", action="append", default=[], metavar="NAME::SEQ::CKPT::WxH",
                   help="another monocular run (e.g. a held-out synthetic sequence), repeatable")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results_file = out / "exp_vo.json"
    results = json.loads(results_file.read_text()) if results_file.is_file() else {}
    for part in args.only.split(","):
        t = time.perf_counter()
        fn = {"synth": exp_synth, "7scenes": exp_7scenes, "mono": exp_mono}[part.strip()]
        got = fn(args, out)
        if part.strip() == "mono" and isinstance(results.get("mono"), dict):
            results["mono"].update(got)  # one entry per sequence: keep the others' earlier runs
        else:
            results[part.strip()] = got
        print(f"  ({part.strip()}: {time.perf_counter() - t:.0f} s, load average {os.getloadavg()[0]:.1f})")
        results_file.write_text(json.dumps(results, indent=2, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
