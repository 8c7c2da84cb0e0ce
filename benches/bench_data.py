"""Training-data throughput on the 7-Scenes excerpt (prints figures; asserts nothing).

    .venv/bin/python benches/bench_data.py [--data ../shared/data] [--frames 500] [--size 320x256]
                                           [--batch 4] [--batches 40] [--no-step]

Measures: the cold frame-cache build (decode + resize every frame once; RGB only, and RGB with
registered depth), the static-filter motion pass, reopening a built cache, one sample in the main
process, and warm-loader throughput in batches/s with 0 and 2 workers (worker start-up reported
apart). For comparison it times what the loader feeds: a DepthNet + PoseNet forward/backward/Adam
step at the same batch and size. The loader keeps up when its batches/s exceeds 1 / step time.
The cache goes to a temporary folder that is removed afterwards.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import torch  # noqa: E402

from scvo.cli._common import parse_size  # noqa: E402
from training.data import DataConfig, SequenceSpec, build_datasets, build_frame_cache, make_loader, set_loader_epoch  # noqa: E402


def _loader_rate(ds, batch, batches, workers, epoch=0):
    loader = make_loader(ds, batch, num_workers=workers, seed=0)
    set_loader_epoch(loader, epoch)
    t0 = time.perf_counter()
    it = iter(loader)
    next(it)
    startup = time.perf_counter() - t0
    n = 0
    t0 = time.perf_counter()
    for _ in it:
        n += 1
        if n >= batches:
            break
    rate = n / (time.perf_counter() - t0)
    del it, loader
    return startup, rate


def _step_time(size, batch, steps=3):
    from depth import DepthNet, PoseNet
    from depth.config import ModelConfig

    cfg = ModelConfig(width=size[0], height=size[1])
    depth_net, pose_net = DepthNet(cfg).train(), PoseNet(cfg).train()
    opt = torch.optim.Adam(list(depth_net.parameters()) + list(pose_net.parameters()), 1e-4)
    tgt = torch.rand(batch, 3, size[1], size[0])
    refs = torch.rand(batch, 2, 3, size[1], size[0])
    times = []
    for _ in range(steps + 1):
        t0 = time.perf_counter()
        loss = sum(d.mean() for d in depth_net(tgt))
        for j in range(2):
            loss = loss + pose_net(tgt, refs[:, j]).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t0)
    return min(times[1:])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data"))
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--size", default="320x256")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--batches", type=int, default=40)
    ap.add_argument("--no-step", action="store_true", help="skip timing the network step")
    args = ap.parse_args()
    size = parse_size(args.size)
    seq_path = Path(args.data) / "7scenes_redkitchen_0-499"
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch threads {torch.get_num_threads()}")
    print(f"data: {seq_path} ({args.frames} frames), training size {size[0]}x{size[1]}, batch {args.batch}")
    print("(timings on a shared machine are noisy)")

    from sequences import open_sequence

    tmp = Path(tempfile.mkdtemp(prefix="scvo-bench-data-"))
    try:
        cfg = DataConfig(sequences=[SequenceSpec(str(seq_path), {"end": args.frames})], width=size[0], height=size[1],
                         cache_dir=str(tmp / "rgb"), load_depth_gt=False)
        for label, with_depth in (("RGB only", False), ("RGB + registered depth", True)):
            seq = open_sequence(seq_path, end=args.frames, load_depth=with_depth)
            t0 = time.perf_counter()
            cache = build_frame_cache(seq, tmp / label.replace(" ", "_"), cfg.cache_size(), threads=2, progress=False)
            dt = time.perf_counter() - t0
            print(f"  cold cache build, {label:<24s} {dt:6.2f} s  ({len(seq) / dt:6.1f} frames/s, cache "
                  f"{cache.size[0]}x{cache.size[1]}, 2 decode threads)")
        seq = open_sequence(seq_path, end=args.frames, load_depth=False)
        build_frame_cache(seq, tmp / "rgb", cfg.cache_size(), threads=2, progress=False)
        t0 = time.perf_counter()
        splits = build_datasets(cfg, progress=False)  # cache reused; computes the motion measure once
        print(f"  static filter (flow, k=1) + dataset build  {time.perf_counter() - t0:6.2f} s  "
              f"({splits.kept_targets[0]} of {splits.possible_targets[0]} targets kept)")
        t0 = time.perf_counter()
        splits = build_datasets(cfg, progress=False)
        print(f"  reopen (everything cached)                 {time.perf_counter() - t0:6.2f} s")
        ds = splits.train
        ds[0]
        t0 = time.perf_counter()
        for i in range(50):
            ds[i % len(ds)]
        print(f"  one augmented sample, main process         {1000 * (time.perf_counter() - t0) / 50:6.2f} ms")
        for workers in (0, 2):
            startup, rate = _loader_rate(ds, args.batch, args.batches, workers)
            print(f"  loader, {workers} workers: {rate:6.1f} batches/s warm ({args.batch * rate:6.1f} samples/s); "
                  f"first batch after {startup:5.2f} s")
        if not args.no_step:
            step = _step_time(size, args.batch)
            print(f"  consumer: DepthNet + 2x PoseNet fwd/bwd/Adam, batch {args.batch}: {step:5.2f} s/step "
                  f"= {1 / step:5.2f} batches/s needed")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
