"""Does CPU bf16 autocast train like float32? The same V3 run (same seed, data, pairs) twice, once
with ``optim.cpu_precision=float32`` and once with ``bfloat16``; prints the loss curves side by side
in windows and their largest relative gap.

    OMP_NUM_THREADS=1 .venv/bin/python benches/check_bf16_curve.py --iterations 200   # 128x96, batch 1

Single-threaded at a small size on purpose: it is a numerics check, not a speed figure (on a CPU
without native bf16 the bf16 run is emulated and ~10x slower). Data: a synthetic sequence written by
``sequences.synth`` (the generator behind ``scvo synth``) with its simulated pseudo-depth.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def _train(seq: Path, tmp: Path, precision: str, args) -> list[dict]:
    from training.config import resolve_config
    from training.trainer import Trainer

    w, h = args.size
    cfg = resolve_config(overrides={
        "out_dir": str(tmp / f"run_{precision}"), "data.sequences": [str(seq)], "size": (w, h),
        "data.cache_dir": str(tmp / "cache"), "data.num_workers": 0, "data.static_filter.measure": "none",
        "data.val_split": "none", "data.pseudo_depth.teacher": "synthetic", "data.pseudo_depth.compute_missing": True,
        "loss.mode": "v3", "optim.batch_size": args.batch, "optim.iterations": args.iterations, "optim.device": "cpu",
        "optim.threads": args.threads, "optim.cpu_precision": precision, "optim.checkpoint_every": 10**6,
        "optim.val_every": 0, "log.progress": False, "optim.seed": 0,
    })
    t0 = time.perf_counter()
    result = Trainer(cfg).fit()
    print(f"{precision}: {args.iterations} iterations in {time.perf_counter() - t0:.0f} s", flush=True)
    return result.history


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--size", default="128x96")
    p.add_argument("--batch", type=int, default=1)
    p.add_argument("--iterations", type=int, default=200)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--window", type=int, default=20)
    p.add_argument("--json", help="also write both histories here")
    args = p.parse_args()
    from scvo.cli._common import parse_size
    from sequences.synth import SynthConfig, generate_sequence

    args.size = parse_size(args.size)
    with tempfile.TemporaryDirectory(prefix="bf16_curve_") as tmp:
        tmp = Path(tmp)
        w, h = args.size
        seq = tmp / "synth"
        generate_sequence(seq, SynthConfig(frames=60, width=int(w * 1.25), height=int(h * 1.25), movers=2, seed=0),
                          progress=False)
        hist = {prec: _train(seq, tmp, prec, args) for prec in ("float32", "bfloat16")}
    if args.json:
        Path(args.json).write_text(json.dumps(hist))
    terms = ("total", "photo", "geometry", "normal", "ranking", "relative_normal")
    print(f"V3 loss, {w}x{h}, batch {args.batch}, {args.threads} thread(s): window means (fp32 / bf16)")
    print(f"{'iters':>9} " + " ".join(f"{t[:8]:>17}" for t in terms))
    worst = 0.0
    n = min(len(hist["float32"]), len(hist["bfloat16"]))
    for s in range(0, n, args.window):
        row = []
        for t in terms:
            a = sum(x[t] for x in hist["float32"][s:s + args.window]) / len(hist["float32"][s:s + args.window])
            b = sum(x[t] for x in hist["bfloat16"][s:s + args.window]) / len(hist["bfloat16"][s:s + args.window])
            row.append(f"{a:8.4f}/{b:8.4f}")
            if t == "total":
                worst = max(worst, abs(a - b) / abs(a))
        print(f"{s + 1:>4}-{min(s + args.window, n):<4} " + " ".join(f"{r:>17}" for r in row))
    first = sum(x["total"] for x in hist["float32"][:args.window]) / args.window
    last = sum(x["total"] for x in hist["float32"][n - args.window:n]) / args.window
    print(f"largest relative gap of the windowed total: {100 * worst:.2f} % "
          f"(fp32 total fell {100 * (1 - last / first):.1f} % from the first to the last window)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
