"""Speed of the synthetic sequence generator (prints figures; asserts nothing).

    .venv/bin/python benches/bench_synth.py [--frames 300] [--size 320x240] [--movers 2] [--repeat 30]

1. ``generate_sequence`` end to end (the `scvo synth` default: 300 frames at 320x240), wall and
   CPU time (CPU counts every thread: Open3D casts rays on all cores);
2. a per-stage breakdown over ``--repeat`` frames: ray casting, shading/textures, pseudo-depth
   (network and exact models), the depth sensor model, writing the four files;
3. the two ways of ray casting movers the design left open: rays moved into each mover's frame
   (cast only inside the projection of its bounding box; what the renderer does) against a
   movers-only ``RaycastingScene`` rebuilt from the posed meshes every frame.

On a shared machine the figures are noisy: the load average is printed with them.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sequences.synth import SynthConfig, build_world, generate_sequence, simulate_pseudo_depth, simulate_sensor_depth  # noqa: E402
from sequences.synth.generate import _write_frame  # noqa: E402


class _Clock:
    def __enter__(self):
        self.wall, self.cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.wall
        self.cpu = time.process_time() - self.cpu


def _per_frame(label: str, fn, n: int) -> None:
    fn(0)  # warm-up
    with _Clock() as c:
        for i in range(n):
            fn(i)
    print(f"  {label:<44s} {1000 * c.wall / n:7.2f} ms/frame wall  {1000 * c.cpu / n:7.2f} ms/frame CPU")


def _movers_rebuilt(world, renderer, i: int):
    """The alternative: a movers-only scene with the posed meshes, built and cast every frame."""
    o3d = renderer._o3d
    rs = o3d.t.geometry.RaycastingScene()
    for model, T in zip(world.movers, world.T_world_movers):
        for s in model.surfaces:
            v = (s.vertices @ T[i][:3, :3].T + T[i][:3, 3]).astype(np.float32)
            rs.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(s.triangles.astype(np.uint32)))
    T_wc = world.T_world_cam[i]
    dirs = (renderer.rays_cam @ T_wc[:3, :3].T).astype(np.float32)
    rays = np.concatenate([np.broadcast_to(T_wc[:3, 3].astype(np.float32), dirs.shape), dirs], 1)
    return rs.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()


def _movers_transformed(world, renderer, i: int):
    """What the renderer does for movers: rays into each body frame, inside the box's projection."""
    T_wc = world.T_world_cam[i]
    R_wc = T_wc[:3, :3].astype(np.float32)
    t_wc = T_wc[:3, 3].astype(np.float32)
    dirs = np.einsum("ij,nj->ni", R_wc, renderer.rays_cam)
    T_cam_world = np.linalg.inv(T_wc)
    for m, T in enumerate(world.T_world_movers):
        sel = renderer._mover_pixels(m, T_cam_world @ T[i])
        if len(sel) == 0:
            continue
        R_mw = T[i][:3, :3].T.astype(np.float32)
        o_m = (R_mw @ (t_wc - T[i][:3, 3].astype(np.float32))).astype(np.float32)
        renderer._cast(renderer._mover_scenes[m], o_m, np.einsum("ij,nj->ni", R_mw, dirs[sel]), renderer._mover_base[m])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--movers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=30, help="frames for the per-stage breakdown")
    args = ap.parse_args()
    w, h = (int(x) for x in args.size.lower().split("x"))
    cfg = SynthConfig(frames=args.frames, width=w, height=h, movers=args.movers, seed=args.seed)
    print(f"# bench_synth  {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load average {os.getloadavg()[0]:.1f} (figures on a shared machine are noisy)")

    with tempfile.TemporaryDirectory() as tmp:
        with _Clock() as c:
            generate_sequence(Path(tmp) / "seq", cfg, progress=False)
        size_mb = sum(p.stat().st_size for p in (Path(tmp) / "seq").rglob("*") if p.is_file()) / 1e6
        print(f"generate_sequence: {cfg.frames} frames {w}x{h}, {cfg.movers} movers: {c.wall:.1f} s wall "
              f"({1000 * c.wall / cfg.frames:.1f} ms/frame), {c.cpu:.1f} s CPU, {size_mb:.0f} MB written")
        print(f"  load average after: {os.getloadavg()[0]:.1f}")

    n = min(args.repeat, cfg.frames)
    world = build_world(dataclasses.replace(cfg, frames=max(n, 3)))
    r = world.renderer()
    rng = np.random.default_rng(0)
    poses = lambda i: (world.T_world_cam[i], [T[i] for T in world.T_world_movers])  # noqa: E731
    print(f"per stage, {n} frames (scene: {len(r.surfaces)} surfaces, {len(r._tri_A)} triangles):")
    _per_frame("render_frame (cast + shade + sensor noise)", lambda i: r.render_frame(*poses(i), rng), n)
    _per_frame("render_frame without movers", lambda i: r.render_frame(world.T_world_cam[i], [], rng), n)
    frames = [r.render_frame(*poses(i), rng) for i in range(n)]
    _per_frame("simulate_pseudo_depth (network, default)", lambda i: simulate_pseudo_depth(frames[i].depth, frames[i].surface, rng, cfg), n)
    exact = dataclasses.replace(cfg, pseudo_model="exact")
    _per_frame("simulate_pseudo_depth (exact)", lambda i: simulate_pseudo_depth(frames[i].depth, frames[i].surface, rng, exact), n)
    _per_frame("simulate_sensor_depth (sensor, default)",
               lambda i: simulate_sensor_depth(frames[i].depth, frames[i].cos_incidence, world.K, rng, cfg), n)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        for d in ("rgb", "depth", "mask", "pseudo_depth"):
            (out / d).mkdir()
        pseudo = simulate_pseudo_depth(frames[0].depth, frames[0].surface, rng, cfg)
        _per_frame("write rgb/depth/mask PNGs + pseudo npy",
                   lambda i: _write_frame(out, f"{i:06d}", frames[i], frames[i].depth, pseudo), n)
    print("movers (both movers of each frame):")
    _per_frame("rays into body frames, box-culled (used)", lambda i: _movers_transformed(world, r, i), n)
    _per_frame("movers-only scene rebuilt per frame", lambda i: _movers_rebuilt(world, r, i), n)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
