"""Training speed and memory on CPU: iterations/s, peak RSS, the data loader's share; V1 vs V3.

Each configuration runs in its own subprocess (so max RSS is its own), on a synthetic sequence
written once by the synthetic generator (V3 reads its simulated pseudo-depth; V1 loads none). A step
is the trainer's own ``_step`` (forward, objective, backward, fused Adam); the loader wait is the
time spent in ``next(loader)`` before each step.

    .venv/bin/python benches/bench_train.py                      # 320x256, batch 4, 2 threads
    .venv/bin/python benches/bench_train.py --size 160x128 --steps 20 --modes v3 --reductions sample batch

Timings on a shared machine are noisy: run it when the machine is quiet, and compare rows of one run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # spinning OpenMP threads starve on a shared machine
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def _one(args) -> dict:
    import resource

    import torch

    from training.config import resolve_config
    from training.trainer import Trainer

    torch.set_num_threads(args.threads)
    w, h = args.size
    over = {
        "out_dir": args.out, "data.sequences": [args.seq], "size": (w, h), "data.cache_dir": args.cache,
        "data.num_workers": args.workers, "data.static_filter.measure": "none", "data.val_split": "none",
        "loss.mode": args.mode, "optim.loss_reduction": args.reduction, "optim.batch_size": args.batch,
        "optim.iterations": 10**6, "optim.device": "cpu", "optim.threads": args.threads, "log.progress": False,
    }
    if args.mode == "v3":
        over.update({"data.pseudo_depth.teacher": "synthetic", "data.pseudo_depth.compute_missing": True})
    trainer = Trainer(resolve_config(overrides=over))
    loader_iter = iter(trainer.train_loader)
    wait, step = [], []
    for k in range(args.warmup + args.steps):
        t0 = time.perf_counter()
        try:
            batch = next(loader_iter)
        except StopIteration:
            loader_iter = iter(trainer.train_loader)
            batch = next(loader_iter)
        t1 = time.perf_counter()
        trainer._step(batch, 0)
        trainer.iteration += 1
        t2 = time.perf_counter()
        if k >= args.warmup:
            wait.append(t1 - t0)
            step.append(t2 - t1)
    total = sum(wait) + sum(step)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"mode": args.mode, "reduction": args.reduction, "workers": args.workers, "size": f"{w}x{h}",
            "batch": args.batch, "threads": args.threads, "steps": args.steps, "it_per_s": args.steps / total,
            "step_s": sum(step) / len(step), "loader_wait_s": sum(wait) / len(wait),
            "loader_share": sum(wait) / total, "max_rss_mb": rss_mb}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--size", default="320x256")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--steps", type=int, default=10)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--modes", nargs="+", default=["v1", "v3"])
    p.add_argument("--reductions", nargs="+", default=["sample"])
    p.add_argument("--workers", nargs="+", type=int, default=[2])
    p.add_argument("--_child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--mode", help=argparse.SUPPRESS)
    p.add_argument("--reduction", help=argparse.SUPPRESS)
    p.add_argument("--seq", help=argparse.SUPPRESS)
    p.add_argument("--cache", help=argparse.SUPPRESS)
    p.add_argument("--out", help=argparse.SUPPRESS)
    p.add_argument("--worker-count", type=int, help=argparse.SUPPRESS)
    args = p.parse_args()
    from scvo.cli._common import parse_size

    args.size = parse_size(args.size)
    if args._child:
        args.workers = args.worker_count
        print(json.dumps(_one(args)))
        return

    from sequences.synth import SynthConfig, generate_sequence

    with tempfile.TemporaryDirectory(prefix="bench_train_") as tmp:
        tmp = Path(tmp)
        w, h = args.size
        seq = tmp / "synth"
        # frames a little larger than the training size, as real data would be
        generate_sequence(seq, SynthConfig(frames=40, width=int(w * 1.25), height=int(h * 1.25), movers=2, seed=0),
                          progress=False)
        rows = []
        for mode in args.modes:
            for reduction in args.reductions:
                for workers in args.workers:
                    cmd = [sys.executable, __file__, "--_child", "--mode", mode, "--reduction", reduction,
                           "--worker-count", str(workers), "--size", f"{w}x{h}", "--batch", str(args.batch),
                           "--threads", str(args.threads), "--steps", str(args.steps), "--warmup", str(args.warmup),
                           "--seq", str(seq), "--cache", str(tmp / "cache"), "--out", str(tmp / f"run_{len(rows)}")]
                    out = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
                    if out.returncode:
                        raise SystemExit(out.stderr[-4000:])
                    rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    print(f"CPU training step, {args.size[0]}x{args.size[1]}, batch {args.batch}, {args.threads} threads, "
          f"{args.steps} steps after {args.warmup} warm-up (os.cpu_count() = {os.cpu_count()})")
    print(f"{'mode':<5} {'reduction':<9} {'workers':>7} {'it/s':>7} {'step s':>7} {'loader s':>8} {'loader %':>8} {'max RSS MB':>10}")
    for r in rows:
        print(f"{r['mode']:<5} {r['reduction']:<9} {r['workers']:>7} {r['it_per_s']:7.3f} {r['step_s']:7.3f} "
              f"{r['loader_wait_s']:8.4f} {100 * r['loader_share']:7.1f}% {r['max_rss_mb']:10.0f}")
    by = {(r["mode"], r["reduction"], r["workers"]): r for r in rows}
    for red in args.reductions:
        for wk in args.workers:
            if ("v1", red, wk) in by and ("v3", red, wk) in by:
                ratio = by[("v1", red, wk)]["it_per_s"] / by[("v3", red, wk)]["it_per_s"]
                print(f"V3 step costs {ratio:.2f}x a V1 step ({red}, {wk} workers)")


if __name__ == "__main__":
    main()
