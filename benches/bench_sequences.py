"""Reading speed of the sequence readers on the shared real data (prints figures; asserts nothing).

    .venv/bin/python benches/bench_sequences.py [--frames 200] [--size 320x256] [--data ../shared/data]

Measures frames/s for reading the 7-Scenes excerpt resized to 320x256 with registered depth,
raw (unregistered) depth, and RGB only; a per-stage breakdown (decode RGB, decode depth, register,
resize); and the DAVIS clip as an image folder and as an mp4 (sequential and random access).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
import warnings
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sequences import open_sequence  # noqa: E402
from sequences.base import read_depth, read_rgb  # noqa: E402


def _rate(seq, n, label, order=None):
    idx = list(range(min(n, len(seq)))) if order is None else order
    seq[idx[0]]  # warm-up (first decode, caches)
    t0 = time.perf_counter()
    for i in tqdm(idx, desc=label, leave=False, disable=not sys.stderr.isatty()):
        seq[i]
    dt = time.perf_counter() - t0
    print(f"  {label:<52s} {len(idx) / dt:7.1f} frames/s  ({1000 * dt / len(idx):6.2f} ms/frame, {len(idx)} frames)")


def _iter_rate(seq, n, label):
    view = seq[: min(n, len(seq))]
    t0 = time.perf_counter()
    count = sum(1 for _ in tqdm(view, desc=label, leave=False, disable=not sys.stderr.isatty()))
    dt = time.perf_counter() - t0
    print(f"  {label:<52s} {count / dt:7.1f} frames/s  ({1000 * dt / count:6.2f} ms/frame, {count} frames)")


def _prefetch_rate(seq, n, label):
    view = seq[: min(n, len(seq))]
    t0 = time.perf_counter()
    count = sum(1 for _ in view.prefetch(threads=2, ahead=4))
    dt = time.perf_counter() - t0
    print(f"  {label:<52s} {count / dt:7.1f} frames/s  ({1000 * dt / count:6.2f} ms/frame, {count} frames)")


def _stage(fn, reps):
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    return 1000 * (time.perf_counter() - t0) / reps


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--size", default="320x256")
    ap.add_argument("--data", default=str(REPO.parent / "shared" / "data"))
    args = ap.parse_args(argv)
    W, H = (int(v) for v in args.size.lower().split("x"))
    data = Path(args.data)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"OpenCV {cv2.__version__} with {cv2.getNumThreads()} threads, numpy {np.__version__}")
    print("(timings on a shared machine are noisy)")

    seven = data / "7scenes_redkitchen_0-499"
    print(f"\n7-Scenes redkitchen excerpt, 640x480 -> {W}x{H}:")
    reg = open_sequence(seven, size=(W, H))
    _rate(reg, args.frames, "RGB + depth registered to RGB + resize")
    _iter_rate(reg, args.frames, "same, by iteration")
    _prefetch_rate(reg, args.frames, "same, prefetch(threads=2)")
    _rate(open_sequence(seven, size=(W, H), register_depth=False), args.frames, "RGB + raw depth (no registration) + resize")
    _rate(open_sequence(seven, size=(W, H), load_depth=False), args.frames, "RGB only + resize")
    _rate(open_sequence(seven), args.frames, "RGB + registered depth, full resolution")

    tf = reg._core.transform
    rgb_path, depth_path = reg.image_path(10), reg.depth_path(10)
    s = reg.sensor
    rgb = read_rgb(rgb_path)
    depth = read_depth(depth_path, s.depth_scale, s.depth_invalid)
    reps = 30
    print("  per stage (ms):"
          f" decode JPEG {_stage(lambda: read_rgb(rgb_path), reps):.2f},"
          f" decode depth PNG {_stage(lambda: read_depth(depth_path, s.depth_scale, s.depth_invalid), reps):.2f},"
          f" register {_stage(lambda: tf.registration(depth), reps):.2f},"
          f" resize RGB {_stage(lambda: tf.image(rgb), reps):.2f},"
          f" resize depth {_stage(lambda: tf.depth(depth), reps):.2f} (includes register)")

    davis = data / "davis_lady_running"
    print(f"\nDAVIS lady-running, 854x480 -> {W}x{H}:")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the intrinsics guess is announced; not the point here
        folder = open_sequence(davis / "lady-running", size=(W, H))
        t0 = time.perf_counter()
        video = open_sequence(davis / "lady-running.mp4", size=(W, H))
        t_open = time.perf_counter() - t0
    print(f"  video open (count check + seek check)                {1000 * t_open:7.1f} ms")
    _rate(folder, args.frames, "image folder (JPEG) + resize")
    _iter_rate(video, args.frames, "mp4, sequential + resize")
    rng = np.random.default_rng(0)
    order = rng.permutation(len(video))[: min(args.frames, len(video))].tolist()
    _rate(video, args.frames, "mp4, random access (seek) + resize", order=order)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
