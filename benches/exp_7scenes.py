"""Experiment: train on the real 7-Scenes excerpt, evaluate depth on held-out frames.

Data: ../shared/data/7scenes_redkitchen_0-499 (640x480, 30 Hz, static kitchen). Frames 0-399 are
training data (the last ``--val-fraction`` of them, 360-399 by default, are the validation split that
picks best.ckpt by AbsRel); frames 400-499 are held out and only evaluated. The sensor depth is
ground truth for evaluation (and validation) only.

Modes:
- ``v1`` (default): SC-Depth V1, purely self-supervised. There is no pseudo-depth teacher model
  on this machine, so this is the honest result.
- ``v3-standin``: SC-DepthV3 with a *stand-in teacher*: the registered sensor depth of each training
  frame after a random per-frame scale (log-uniform 0.3-3) and a positive shift, a
  monotone gamma (0.85-1.15) and Gaussian smoothing, sensor holes filled with the nearest depth.
  It leaks sensor structure into training, so it is not a self-supervised result; it shows what the
  V3 terms do with a teacher of the right kind, and is labelled as such everywhere.

    OMP_WAIT_POLICY=PASSIVE .venv/bin/python benches/exp_7scenes.py --work /work/runs/exp_7scenes \\
        --size 160x128 --iterations 1500 --modes v1
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
DEFAULT_SEQ = REPO.parent / "shared" / "data" / "7scenes_redkitchen_0-499"


def write_standin_teacher(seq_path: Path, out: Path, end: int, seed: int = 0) -> Path:
    """The stand-in teacher's maps (<frame_id>.npy, depth-like, defined everywhere) for frames [0, end).

    Per frame: sensor holes filled with the nearest valid depth (a teacher predicts every pixel),
    Gaussian smoothing (sigma 2 px at 640x480), then depth/median -> scale * ((.)^gamma + shift) with
    scale log-uniform in [0.3, 3], gamma in [0.85, 1.15], shift in [-0.5 min, 0.3] (stays positive).
    """
    import cv2
    import numpy as np
    from scipy import ndimage
    from tqdm import tqdm

    from sequences import open_sequence

    out.mkdir(parents=True, exist_ok=True)
    seq = open_sequence(seq_path, end=end)
    rng = np.random.default_rng(seed)
    for i in tqdm(range(len(seq)), desc="stand-in teacher", unit="frame"):
        target = out / f"{seq.frame_id(i)}.npy"
        scale = float(np.exp(rng.uniform(np.log(0.3), np.log(3.0))))
        gamma = float(rng.uniform(0.85, 1.15))
        shift_u = float(rng.uniform(0.0, 1.0))
        if target.exists():
            continue
        d = seq[i].depth.astype(np.float32)
        valid = d > 0
        if not valid.any():
            raise SystemExit(f"{seq.image_path(i)}: no valid sensor depth for the stand-in teacher")
        _, (iy, ix) = ndimage.distance_transform_edt(~valid, return_indices=True)
        filled = cv2.GaussianBlur(d[iy, ix], (0, 0), 2.0)
        rel = (filled / float(np.median(filled))) ** gamma
        lo = -0.5 * float(rel.min())
        shift = lo + shift_u * (0.3 - lo)
        np.save(target, (scale * (rel + shift)).astype(np.float32))
    return out


def _train(mode: str, work: Path, seq: Path, args) -> Path:
    from depth.checkpoint import load_checkpoint

    out = work / mode
    last = out / "last.ckpt"
    done = load_checkpoint(last, build=False).extra["iteration"] if last.exists() else 0
    if done >= args.iterations:
        print(f"{mode}: already trained to {done}", flush=True)
        return out
    cfg_file = work / f"{mode}_config.yaml"
    if not done:
        import yaml

        data = {"path": str(seq), "options": {"end": args.train_end}}
        spec = {"data": {"sequences": [data]}}
        if mode == "v3-standin":
            teacher = write_standin_teacher(seq, work / "standin_teacher", args.train_end)
            spec["data"]["pseudo_depth"] = {"teacher": f"folder:{teacher}", "name": "standin",
                                            "cache_dir": str(work / "pseudo_cache"), "compute_missing": True}
        cfg_file.write_text(yaml.safe_dump(spec))
    cmd = [sys.executable, "-m", "scvo", "train", "--out", str(out), "--iterations", str(args.iterations)]
    if done:
        cmd += ["--resume"]
    else:
        cmd += ["--config", str(cfg_file), "--mode", "v1" if mode == "v1" else "v3", "--size", args.size,
                "--batch-size", str(args.batch_size), "--seed", str(args.seed), "--frame-skip", str(args.frame_skip),
                "--val-split", "range", "--val-fraction", str(args.val_fraction), "--val-every", str(args.val_every),
                "--checkpoint-every", str(args.checkpoint_every), "--log-every", "25", "--workers", str(args.workers),
                "--threads", str(args.threads), "--cache-dir", str(work / "cache"), "--device", "cpu",
                "--set", "optim.val_batches=10"]
    print("$ " + " ".join(cmd), flush=True)
    with open(work / f"{mode}.log", "a") as log:
        code = subprocess.call(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    if code:
        raise SystemExit(f"{mode}: scvo train exited with {code}; see {work / f'{mode}.log'}")
    return out


def _evaluate(model, seq, label: str, work: Path, figure: bool) -> dict:
    from training.eval_depth import evaluate_depth, save_figure

    res = evaluate_depth(model, seq, frames=f"{args_global.test_start}:{args_global.test_end}", device="cpu",
                         figure_frames=4 if figure else 0, progress=False)
    if figure:
        save_figure(res, work / f"eval_{label}.png", title=f"{label} on 7-Scenes frames "
                    f"{args_global.test_start}-{args_global.test_end - 1}")
    m = res.metrics
    return {"label": label, "abs_rel": m["abs_rel"], "sq_rel": m["sq_rel"], "rms": m["rms"], "a1": m["a1"],
            "a2": m["a2"], "a3": m["a3"], "images": m["num_images"], "scale_mean": m["scale_mean"]}


args_global = None


def main() -> None:
    global args_global
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seq", default=str(DEFAULT_SEQ))
    p.add_argument("--work", default="/work/runs/exp_7scenes", help="runs and results (outside the repo)")
    p.add_argument("--modes", nargs="+", default=["v1"], choices=["v1", "v3-standin"])
    p.add_argument("--size", default="160x128")
    p.add_argument("--iterations", type=int, default=1500)
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frame-skip", type=int, default=4, help="references t-K, t+K (motion is ~4 px/frame at 640x480)")
    p.add_argument("--train-end", type=int, default=400, help="frames [0, END) are training data")
    p.add_argument("--test-start", type=int, default=400)
    p.add_argument("--test-end", type=int, default=500)
    p.add_argument("--val-fraction", type=float, default=0.1)
    p.add_argument("--val-every", type=int, default=250)
    p.add_argument("--checkpoint-every", type=int, default=250)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--threads", type=int, default=2)
    args = args_global = p.parse_args()
    if args.test_start < args.train_end:
        raise SystemExit("held-out frames overlap the training frames")
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)

    import torch

    from depth import DepthNet, ModelConfig
    from depth.checkpoint import load_checkpoint
    from scvo.cli._common import parse_size
    from sequences import open_sequence

    seq = open_sequence(args.seq)
    w, h = parse_size(args.size)
    torch.manual_seed(args.seed)
    rows = [_evaluate(DepthNet(ModelConfig(width=w, height=h)).eval(), seq, "untrained", work, True)]
    for mode in args.modes:
        t = time.perf_counter()
        out = _train(mode, work, Path(args.seq), args)
        for name in ("last", "best"):
            c = load_checkpoint(out / f"{name}.ckpt")
            row = _evaluate(c, seq, f"{mode}-{name}", work, name == "best")
            row["iterations"] = c.extra["iteration"]
            row["checkpoint"] = str(out / f"{name}.ckpt")
            rows.append(row)
        rows[-1]["session_s"] = time.perf_counter() - t
        last = load_checkpoint(out / "last.ckpt", build=False)
        rows[-2]["train_wall_s"] = rows[-1]["train_wall_s"] = last.extra["elapsed_s"]
    (work / "results.json").write_text(json.dumps({"args": vars(args), "rows": rows}, indent=2))
    print(f"\n7-Scenes redkitchen frames {args.test_start}-{args.test_end - 1} (held out; trained on 0-{args.train_end - 1}), "
          f"{args.size}, batch {args.batch_size}, frame skip {args.frame_skip}, seed {args.seed}")
    print(f"{'model':<16} {'iters':>6} {'train min':>9} {'AbsRel':>7} {'SqRel':>7} {'RMS':>6} {'δ1':>6} {'δ2':>6} {'δ3':>6}")
    for r in rows:
        print(f"{r['label']:<16} {r.get('iterations', 0):>6} {r.get('train_wall_s', 0) / 60:>9.1f} {r['abs_rel']:7.4f} "
              f"{r['sq_rel']:7.4f} {r['rms']:6.3f} {r['a1']:6.3f} {r['a2']:6.3f} {r['a3']:6.3f}")
    for r in rows[1:]:
        if r["label"].endswith("-best"):
            print(f"best checkpoint: {r['checkpoint']}")


if __name__ == "__main__":
    main()
