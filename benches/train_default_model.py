"""Recipe: (re)make the default model that ships in depth/weights/scvo_default.ckpt.

SC-Depth V1 (self-supervised; no teacher model exists here) DepthNet + PoseNet (ResNet-18) trained on
- ``--synth N`` varied synthetic sequences from ``scvo synth`` (seeds, room sizes, fields of view,
  camera speeds / rotation / yaw drift, 1-4 movers, sensor noise), rendered into ``--work``;
- the real excerpts in ../shared/data: 7-Scenes redkitchen frames 0-399 ONLY (400-499 stay held out
  for `scvo eval-depth ... --frames 400:500`), KITTI 07 0-159 and DAVIS lady-running (intrinsics
  guessed from a 60 deg field of view: the clip states none).
or, with ``--mode v3``, SC-DepthV3 (photometric, geometry consistency, the teacher's normal, ranking
and relative-normal losses) on the synthetic sequences alone, whose simulated single-image teacher
(``scvo synth``'s pseudo_depth/: per-frame scale and shift, gamma, smooth distortion, soft edges)
stands in for the LeReS teacher that cannot be downloaded here.
Then the weights are stored as a compact inference checkpoint (int8 per-channel by default: the
ResNet-18 pair is 26.8 M parameters, 54 MB in float16, 27 MB in int8; the size budget is 30 MB).

What ships was made in three stages on 2-core CPU VMs. Stages 1-2 (V1, the CI VM shared with ~7
other jobs: 10-17 s per iteration, so only a few hundred iterations fitted in an hour):
    python benches/train_default_model.py --work W --threads 1 --iterations 100            # batch 4, lr 1e-4
    python benches/train_default_model.py --work W --threads 1 --run default_b --minutes 25 \\
        --batch-size 2 --lr 2e-4 --init W/default/last.ckpt                                # batch 2, lr 2e-4
That V1 model (shipped until stage 3 replaced it) predicted flat depth: a per-frame log-depth
spread of 0.003 on 7-Scenes frames 400-499 with no correlation to the truth (-0.06). A V1 stage
with more parallax did not change that (from those weights, references two frames away and every
second 7-Scenes frame, 500 iterations in 24 min: AbsRel 0.3715 against 0.3776, smoothness ~1e-6;
``--run default_c --minutes 50 --seed 1 --frame-skip 2 --stride-7scenes 2``). Stage 3 (SC-DepthV3 on
the ten synthetic sequences with their simulated teacher, one job at a time on a 2-core AMD EPYC
VM, ~2.4 s per iteration, 1002 iterations in 40 min; the ranking loss fell from 0.69 to 0.26 within
200 iterations, 0.09 at the end):
    python benches/train_default_model.py --work W --mode v3 --run default_v3 --minutes 40 \\
        --init W/default_b/last.ckpt --install
On real frames it is no longer flat (7-Scenes 400-499: log-depth spread 0.14, correlation with
the truth 0.43; AbsRel 0.340 against 0.378), and as the warm start of an 8-minute adaptation it
gave KITTI 07 0-159 0.38-0.63 m monocular ATE against 0.95-1.43 m from the V1 model (in-sample
adaptation; README, *The shipped model*).
On a GPU the same recipe trains far longer and bigger, e.g.
    .venv/bin/python benches/train_default_model.py --work runs/default --device cuda --size 320x256 \\
        --iterations 100000 --synth 40 --frames 300 --install

Stages are skipped when their outputs exist (the synthetic sequences; training resumes last.ckpt).
``--install`` writes the result into depth/weights/scvo_default.ckpt (else WORK/scvo_default.ckpt).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
SHARED = Path(os.environ.get("SCVO_SHARED_DATA", REPO.parent / "shared" / "data"))

# (movers, SynthConfig fields) per synthetic sequence; cycled (with new seeds) when --synth is larger
VARIANTS = [
    (1, {"camera_speed": 0.3}),
    (2, {"camera_speed": 0.5, "camera_yaw_drift_deg_s": 15.0}),
    (3, {"camera_speed": 0.2, "fov_deg": 55.0}),
    (1, {"camera_speed": 0.6, "camera_max_rotation_deg_s": 45.0, "fov_deg": 75.0}),
    (2, {"camera_speed": 0.4, "camera_yaw_drift_deg_s": -20.0, "camera_pitch_deg": -5.0}),
    (4, {"camera_speed": 0.3, "mover_speed": 1.4}),
    (1, {"camera_speed": 0.8, "camera_reach": 1.5, "room_size": (9.0, 8.0, 3.2)}),
    (2, {"camera_speed": 0.25, "camera_max_rotation_deg_s": 60.0, "camera_yaw_drift_deg_s": 30.0,
         "room_size": (5.0, 4.5, 2.6)}),
    (3, {"camera_speed": 0.4, "fov_deg": 85.0, "camera_pitch_deg": -20.0}),
    (2, {"camera_speed": 0.35, "fov_deg": 50.0, "mover_speed": 0.6, "rgb_noise_std": 3.0}),
]


def make_synthetic(work: Path, count: int, frames: int, size: tuple[int, int]) -> list[Path]:
    from sequences.synth import SynthConfig, generate_sequence

    out = []
    for i in range(count):
        movers, fields = VARIANTS[i % len(VARIANTS)]
        path = work / "synth" / "abcdefghijklmnopqrstuvwxyz"[i % 26] if i < 26 else work / "synth" / f"s{i:03d}"
        if not (path / "rgb.txt").exists():
            cfg = SynthConfig(frames=frames, width=size[0], height=size[1], movers=movers, seed=101 + i, **fields)
            generate_sequence(path, cfg, overwrite=path.exists(), progress=False)
            print(f"synth {path.name}: {frames} frames, {movers} mover(s), {fields}", flush=True)
        out.append(path)
    return out


def train_config(args, synth: list[Path]):
    from training.config import resolve_config

    overrides = {
        "out_dir": str(args.work / args.run),
        "size": args.size,
        "data.num_workers": args.workers,
        "data.load_depth_gt": False,
        "data.load_masks": False,
        "data.cache_dir": str(args.work / "cache"),
        "data.frame_skip": args.frame_skip,
        "optim.iterations": args.iterations,
        "optim.batch_size": args.batch_size,
        "optim.lr": args.lr,
        "init.checkpoint": str(args.init) if args.init else "",
        "optim.threads": args.threads,
        "optim.device": args.device,
        "optim.val_every": 0,
        "optim.checkpoint_every": args.checkpoint_every,
        "seed": args.seed,
    }
    if args.mode == "v3":  # the synthetic sequences alone: the real excerpts have no teacher here
        overrides.update({
            "loss.mode": "v3",
            "data.sequences": [str(p) for p in synth],
            "data.pseudo_depth.teacher": "synthetic",  # the generator's simulated single-image depth
            "data.pseudo_depth.compute_missing": True,
        })
        return resolve_config(overrides=overrides)
    overrides.update({
        "loss.mode": "v1",
        "data.sequences": [str(p) for p in synth] + [
            # 400-499 held out; a stride > 1 gives the slow hand-held camera the parallax the others have
            {"path": str(SHARED / "7scenes_redkitchen_0-499"), "options": {"end": 400, "stride": args.stride_7scenes}},
            str(SHARED / "kitti07_0-159"),
            {"path": str(SHARED / "davis_lady_running" / "lady-running.mp4"), "options": {"fov_deg": 60.0}},
        ],
        "data.accept_guessed_intrinsics": True,  # DAVIS states no K: its 60 deg guess is accepted knowingly
    })
    return resolve_config(overrides=overrides)


def main() -> int:
    from scvo.cli._common import parse_size

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--work", type=Path, required=True, help="folder for the synthetic data, cache and the run")
    ap.add_argument("--synth", type=int, default=10, help="synthetic sequences (default 10)")
    ap.add_argument("--frames", type=int, default=120, help="frames per synthetic sequence (default 120)")
    ap.add_argument("--synth-size", type=parse_size, default=(200, 160), help="synthetic render size (default 200x160)")
    ap.add_argument("--size", type=parse_size, default=(160, 128), help="training size (default 160x128)")
    ap.add_argument("--mode", choices=("v1", "v3"), default="v1",
                    help="v1: synthetic + real excerpts, no teacher; v3: the synthetic sequences with their "
                         "simulated teacher (SC-DepthV3's losses)")
    ap.add_argument("--iterations", type=int, default=100_000, help="iteration cap (default 100000)")
    ap.add_argument("--minutes", type=float, default=None, help="training-time budget (default: none)")
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--frame-skip", type=int, default=1, help="references t-k and t+k for every sequence (default 1)")
    ap.add_argument("--stride-7scenes", type=int, default=1, help="every n-th 7-Scenes frame (default 1; ~1 px per frame at 160x128)")
    ap.add_argument("--init", type=Path, default=None, help="start from this checkpoint's weights (a second stage)")
    ap.add_argument("--run", default="default", help="run folder name inside --work (default 'default')")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's default)")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--checkpoint-every", type=int, default=100)
    ap.add_argument("--weights", choices=("int8", "float16"), default="int8", help="stored weights (default int8)")
    ap.add_argument("--install", action="store_true", help="write depth/weights/scvo_default.ckpt")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)

    from depth.checkpoint import DEFAULT_MODEL_NAME, export_inference_checkpoint
    from training.trainer import Trainer

    t0 = time.perf_counter()
    synth = make_synthetic(args.work, args.synth, args.frames, args.synth_size)
    cfg = train_config(args, synth)
    resume = (Path(cfg.out_dir) / "last.ckpt").exists()
    result = Trainer(cfg, resume=resume).fit(time_budget_s=None if args.minutes is None else args.minutes * 60)
    dst = REPO / "depth" / "weights" / DEFAULT_MODEL_NAME if args.install else args.work / DEFAULT_MODEL_NAME
    export_inference_checkpoint(Path(cfg.out_dir) / "last.ckpt", dst, encoding=args.weights,
                                metadata={"recipe": f"benches/train_default_model.py --mode {args.mode}",
                                          "iteration": result.iterations})
    print(f"trained {result.iterations} iterations ({result.wall_s:.0f} s of training, {time.perf_counter() - t0:.0f} s "
          f"in all) -> {dst} ({dst.stat().st_size / 1e6:.1f} MB, {args.weights})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
