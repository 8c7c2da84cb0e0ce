"""Training step time on CPU against the plain reference implementation (benches/reference), as
same-run ratios: scvo's trainer step vs an sc_depth_pl-style eager float32 step on the same batches.

    .venv/bin/python benches/bench_train.py                      # V3, 320x256, batch 4, 2 threads
    .venv/bin/python benches/bench_train.py --modes v1 v3 --variants scvo scvo_cl scvo_batch reference --steps 5

Variants (all in one process, timed round-robin on the same batch, so load from other processes hits
them alike; medians):
- ``scvo``: ``Trainer._step`` with the defaults (NCHW, float32, per-sample reduction);
- ``scvo_cl``: the same with ``optim.channels_last=True`` (what channels-last buys);
- ``scvo_batch``: ``optim.loss_reduction=batch`` (one objective call for the batch, as sc_depth_pl);
- ``scvo_upsampled``: the defaults with DepthNet's decoder in its upsample + concatenate + conv3x3
  form instead of ``depth.upsample_conv``'s transposed conv (same function; what the rewrite buys);
- ``scvo_bf16``: ``optim.cpu_precision=bfloat16`` (emulated, and slow, on CPUs without AMX / AVX512-BF16);
- ``reference``: ``benches.reference.ReferenceTrainer`` (separate network calls per frame, per-pair
  warps, plain SSIM, ``torch.optim.Adam`` defaults) starting from the same weights.
A step is forward, objective, backward and Adam; the batch is loaded (0 workers) before the timer.
The floor (``--no-floor`` skips it): the step's convolution FLOPs (forward and backward, counted by
``torch.utils.flop_counter`` on one scvo step) divided by this CPU's float32 matrix-multiply rate
(2048x2048 sgemm, same threads, measured in the same run) — the time the convolutions alone would
take at the rate of the best-tuned kernel this CPU runs, as a ratio against the reference step.
Data: a synthetic sequence written by the synthetic generator (V3 reads its simulated pseudo-depth).
On a shared machine the absolute times are noisy: read the ratios, and the load average printed.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # spinning OpenMP threads starve on a shared machine
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

VARIANTS = {
    "scvo": {},
    "scvo_cl": {"optim.channels_last": True},
    "scvo_batch": {"optim.loss_reduction": "batch"},
    "scvo_upsampled": {},
    "scvo_bf16": {"optim.cpu_precision": "bfloat16"},
    "reference": None,
}


def _trainer(seq: Path, tmp: Path, mode: str, name: str, args):
    from training.config import resolve_config
    from training.trainer import Trainer

    w, h = args.size
    over = {
        "out_dir": str(tmp / f"run_{mode}_{name}"), "data.sequences": [str(seq)], "size": (w, h),
        "data.cache_dir": str(tmp / "cache"), "data.num_workers": 0, "data.static_filter.measure": "none",
        "data.val_split": "none", "loss.mode": mode, "optim.batch_size": args.batch, "optim.iterations": 10**6,
        "optim.device": "cpu", "optim.threads": args.threads, "optim.val_every": 0, "log.progress": False,
    }
    if mode == "v3":
        over.update({"data.pseudo_depth.teacher": "synthetic", "data.pseudo_depth.compute_missing": True})
    over.update(VARIANTS[name] or {})
    return Trainer(resolve_config(overrides=over))


def _upsampled_decoder_forward(self, features, all_scales=True):
    """DepthDecoder.forward as the reference decoders write it: nearest 2x upsampling, concatenation
    with the skip, conv3x3 + ELU (the same function as depth.upsample_conv's)."""
    import torch
    import torch.nn.functional as F

    x = features[-1]
    out = []
    for i in range(len(self.upconv0) - 1, -1, -1):
        x = F.interpolate(self.upconv0[i](x), scale_factor=2.0, mode="nearest")
        if i > 0:
            x = torch.cat([x, features[i - 1]], dim=1)
        x = self.upconv1[i](x)
        if i < self.num_scales and (all_scales or i == 0):
            out.append(self._head(i, x))
    return out[::-1]


def bench_mode(seq: Path, tmp: Path, mode: str, args) -> dict:
    import torch

    from benches.reference import ReferenceTrainer

    steps: dict[str, callable] = {}
    first = None
    for name in args.variants:
        if name == "reference":
            continue
        trainer = _trainer(seq, tmp, mode, name, args)
        if name == "scvo_upsampled":
            import types

            decoder = trainer.depth_net.decoder
            decoder.forward = types.MethodType(_upsampled_decoder_forward, decoder)
        first = first or trainer

        def run(batch, t=trainer):
            t._step(batch, 0)
            t.iteration += 1

        steps[name] = run
    if first is None:  # reference alone: a trainer still provides the data and the starting weights
        first = _trainer(seq, tmp, mode, "scvo", args)
    if "reference" in args.variants:
        ref = ReferenceTrainer(first.cfg.loss, lr=first.cfg.optim.lr, from_scvo=(first.depth_net, first.pose_net))
        steps["reference"] = lambda batch: ref.step(batch)
    torch.set_num_threads(args.threads)

    loader = iter(first.train_loader)

    def next_batch():
        nonlocal loader
        try:
            return next(loader)
        except StopIteration:
            loader = iter(first.train_loader)
            return next(loader)

    times = {n: [] for n in steps}
    cpu = {n: [] for n in steps}  # process CPU time (all threads): steadier than wall time under load
    load_s = []
    order = list(steps)
    for k in range(args.warmup + args.steps):
        t0 = time.perf_counter()
        batch = next_batch()
        load_s.append(time.perf_counter() - t0)
        # rotate the order each round, so no variant always runs first after the loader
        for name in order[k % len(order):] + order[:k % len(order)]:
            t0, c0 = time.perf_counter(), time.process_time()
            steps[name](batch)
            if k >= args.warmup:
                times[name].append(time.perf_counter() - t0)
                cpu[name].append(time.process_time() - c0)
        print(f"  {mode} round {k + 1}/{args.warmup + args.steps}: "
              + ", ".join(f"{n} {times[n][-1]:.2f} s" for n in order if times[n]), file=sys.stderr, flush=True)
    out = {"times": times, "cpu": cpu, "load_s": statistics.median(load_s)}
    if args.floor:
        out["conv_flops"] = _conv_flops(first, next_batch())
    return out


def _conv_flops(trainer, batch) -> float:
    """Convolution FLOPs (forward + backward) of one trainer step."""
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        trainer._step(batch, 0)
    trainer.iteration += 1
    return float(sum(v for op, v in counter.get_flop_counts()["Global"].items() if "convolution" in str(op)))


def sgemm_gflops(threads: int, n: int = 2048, reps: int = 10) -> float:
    """float32 n x n matrix-multiply rate (GFLOP/s), best of three timings."""
    import torch

    torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(3):
        a @ b
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(reps):
            a @ b
        best = min(best, time.perf_counter() - t0)
    return 2.0 * n**3 * reps / best / 1e9


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--size", default="320x256")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--steps", type=int, default=5, help="timed rounds (each runs every variant once)")
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--modes", nargs="+", default=["v3"], choices=("v1", "v3"))
    p.add_argument("--variants", nargs="+", default=["scvo", "scvo_cl", "reference"], choices=tuple(VARIANTS))
    p.add_argument("--no-floor", dest="floor", action="store_false",
                   help="skip the convolution-FLOP floor (one more step and a matrix-multiply timing)")
    args = p.parse_args()
    from scvo.cli._common import parse_size
    from sequences.synth import SynthConfig, generate_sequence

    args.size = parse_size(args.size)
    w, h = args.size
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench_train_") as tmp:
        tmp = Path(tmp)
        seq = tmp / "synth"
        # frames a little larger than the training size, as real data would be
        generate_sequence(seq, SynthConfig(frames=40, width=int(w * 1.25), height=int(h * 1.25), movers=2, seed=0),
                          progress=False)
        results = {mode: bench_mode(seq, tmp, mode, args) for mode in args.modes}
    gemm = sgemm_gflops(args.threads) if args.floor else float("nan")
    load1 = os.getloadavg()
    print(f"\nCPU training step, {w}x{h}, batch {args.batch}, {args.threads} threads, median of {args.steps} "
          f"interleaved rounds after {args.warmup} warm-up (os.cpu_count() = {os.cpu_count()}, "
          f"load average {load0[0]:.1f} before / {load1[0]:.1f} after)")
    print(f"{'mode':<5} {'variant':<11} {'step s':>7} {'min s':>7} {'x reference':>11} {'CPU s':>7} {'CPU x ref':>9}")
    for mode, res in results.items():
        med = {n: statistics.median(t) for n, t in res["times"].items()}
        cmed = {n: statistics.median(t) for n, t in res["cpu"].items()}
        for name, m in med.items():
            ratio = m / med["reference"] if "reference" in med else float("nan")
            cratio = cmed[name] / cmed["reference"] if "reference" in cmed else float("nan")
            print(f"{mode:<5} {name:<11} {m:7.2f} {min(res['times'][name]):7.2f} {ratio:11.2f} {cmed[name]:7.2f} {cratio:9.2f}")
        print(f"{mode:<5} (batch load, 0 workers: {res['load_s']:.3f} s, not in the step times)")
        if "scvo" in med and "reference" in med:
            r, rc = med["scvo"] / med["reference"], cmed["scvo"] / cmed["reference"]
            print(f"{mode.upper()} training step: scvo / reference = {r:.2f} wall, {rc:.2f} CPU time "
                  f"({'meets' if r <= 0.5 else 'misses'} the <= 0.5 target)")
        if "conv_flops" in res:
            floor_s = res["conv_flops"] / (gemm * 1e9)
            rel = f" = {floor_s / med['reference']:.2f}x reference" if "reference" in med else ""
            print(f"{mode.upper()} floor: {res['conv_flops'] / 1e9:.0f} GFLOP of convolutions (forward + backward) per step at "
                  f"this CPU's sgemm rate ({gemm:.0f} GFLOP/s, {args.threads} threads) take {floor_s:.2f} s{rel}")


if __name__ == "__main__":
    main()
