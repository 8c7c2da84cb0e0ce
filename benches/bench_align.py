"""Frame alignment: speed per frame pair and accuracy of frame-to-frame chaining on real data.

Prints, for the direct aligner and Open3D's RGB-D odometry:
- ms per frame pair at 320x256 and 640x480 (real 7-Scenes frames, registered sensor depth);
- the compiled (numba) aligner against its numpy reference, and the residual kernel in numpy, numba
  and a torch port of it (same maths) at those point counts;
- ATE (SE(3) Umeyama, 0.02 s association) of chaining frame to frame over the first N frames at
  320x256, each frame aligned to the previous one from an identity or constant-velocity guess.

    .venv/bin/python benches/bench_align.py [--frames 200] [--data ../shared/data/7scenes_redkitchen_0-499]

Timings on a shared 2-core machine are noisy: the script reports the median of several runs and
the load average.
"""

from __future__ import annotations

import argparse
import dataclasses
import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as tests/conftest.py: no OpenMP spinning on a shared machine
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from sequences import open_sequence  # noqa: E402
from sequences.evaluation import evaluate_trajectory  # noqa: E402
from sequences.trajectory import Trajectory  # noqa: E402
from vo.align import AlignConfig, Open3DOdometryConfig, align_prepared, open3d_align, prepare_frame, prepare_reference  # noqa: E402
from vo.align.direct import evaluate_residuals  # noqa: E402

DEFAULT_DATA = REPO.parent / "shared" / "data" / "7scenes_redkitchen_0-499"


class Timing(float):
    """Median milliseconds (a float) that also remembers the best run: under load the best run is
    closer to what an idle machine does."""

    best: float

    def __str__(self):
        return f"{float(self):6.1f} ms (best {self.best:5.1f})"


def _median_ms(fn, repeat: int) -> Timing:
    fn()  # warm-up
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    out = Timing(1e3 * float(np.median(times)))
    out.best = 1e3 * float(np.min(times))
    return out


def _summary(ts: list[Timing]) -> str:
    """Median over pairs of the per-pair medians, and the best run over all pairs."""
    return f"{np.median(ts):6.1f} ms (best {min(t.best for t in ts):5.1f})"


def bench_speed(data: Path, size, repeat: int) -> None:
    seq = open_sequence(data, size=size)
    cfg, ocfg = AlignConfig(), Open3DOdometryConfig()
    cfg_np = AlignConfig(backend="numpy")  # the numpy reference of the compiled inner loop
    pairs = [(i, i + 5) for i in (0, 100, 200, 300)]
    t_ref, t_frame, t_align, t_align_np, t_o3d, its = [], [], [], [], [], []
    for i, j in pairs:
        fi, fj = seq[i], seq[j]
        ref = prepare_reference(fi.image, fi.depth, fi.K, cfg)
        fr = prepare_frame(fj.image, fj.depth, fi.K, cfg)
        t_ref.append(_median_ms(lambda: prepare_reference(fi.image, fi.depth, fi.K, cfg), repeat))
        t_frame.append(_median_ms(lambda: prepare_frame(fj.image, fj.depth, fi.K, cfg), repeat))
        t_align.append(_median_ms(lambda: align_prepared(ref, fr, np.eye(4), cfg), repeat))
        t_align_np.append(_median_ms(lambda: align_prepared(ref, fr, np.eye(4), cfg_np), repeat))
        its.append(align_prepared(ref, fr, np.eye(4), cfg).iterations)
        t_o3d.append(
            _median_ms(lambda: open3d_align(fi.image, fi.depth, fj.image, fj.depth, fi.K, np.eye(4), ocfg), repeat)
        )
    w, h = size
    n_pts = [len(level.points) for level in ref.levels]
    print(f"\n== speed at {w}x{h} (median of {repeat} runs x 4 real pairs 5 frames apart; best run) ==")
    print(f"direct: prepare_reference {_summary(t_ref)} once per keyframe; points per level {n_pts}")
    print(f"direct: prepare_frame     {_summary(t_frame)}")
    print(f"direct: align_prepared    {_summary(t_align)} ({np.median(its):.0f} LM iterations; backend {cfg.backend})")
    print(f"direct: align_prepared    {_summary(t_align_np)} with backend numpy "
          f"(ratio compiled / numpy {np.median(t_align) / np.median(t_align_np):.2f})")
    print(f"direct: per frame pair    {np.median(t_frame) + np.median(t_align):6.1f} ms (frame + align, medians)")
    print(f"open3d: rgbd_odometry     {_summary(t_o3d)} incl. information matrix")
    bench_kernel(ref, fr, cfg, repeat)


def bench_kernel(ref, fr, cfg, repeat: int) -> None:
    """One residual + Jacobian evaluation of the finest level: numpy (the reference), the compiled
    kernel (the default backend) and a faithful torch port, checked to give the same numbers first."""
    import torch

    level, stack = ref.levels[0], fr.stacks[0]
    # a small motion, so sample positions are not exact pixel centres (where float rounding of the
    # two projections decides which 2x2 block is read)
    c, s_ = np.cos(np.radians(0.3)), np.sin(np.radians(0.3))
    T = np.array([[c, 0, s_, 0.005], [0, 1, 0, -0.003], [-s_, 0, c, 0.004], [0, 0, 0, 1.0]])
    ab = (1.0, 0.0)
    tl = {
        "X": torch.from_numpy(level.points),
        "I": torch.from_numpy(level.intensity),
        "J": torch.from_numpy(level.J_photo),
        "ok": torch.from_numpy(level.photo_ok),
        "stack": torch.from_numpy(stack).permute(2, 0, 1)[None].contiguous(),
        "K": level.K,
        "min_depth": cfg.min_depth,
    }
    tl["dmin"] = -torch.nn.functional.max_pool2d(-tl["stack"][:, 1:2], 2, stride=1)  # per frame, not timed
    Tt = torch.from_numpy(T.astype(np.float32))
    cfg_np, cfg_nb = dataclasses.replace(cfg, backend="numpy"), dataclasses.replace(cfg, backend="numba")
    res = evaluate_residuals(level, stack, T, ab, cfg_np)
    res_nb = evaluate_residuals(level, stack, T, ab, cfg_nb)
    np.testing.assert_allclose(res_nb.r, res.r, rtol=1e-4, atol=3e-5, err_msg="numba residuals")
    th = _torch_residuals(tl, Tt, ab)
    q = level.points @ (level.K @ T[:3, :3]).T + level.K @ T[:3, 3]
    u, v = q[:, 0] / q[:, 2], q[:, 1] / q[:, 2]
    clear = (np.abs(u - np.rint(u)) > 1e-3) & (np.abs(v - np.rint(v)) > 1e-3)  # no block ambiguity
    m = res.m_geo & clear  # rows of points without a geometric residual carry no meaning
    for name, a, b in zip(("r_photo", "J_photo", "r_geo", "J_geo"), (res.r_photo, res.J_photo, res.r_geo[clear], res.J_geo[m]),
                          (th[0], th[1], th[2][torch.from_numpy(clear)], th[3][torch.from_numpy(m)])):
        np.testing.assert_allclose(a, b.numpy(), rtol=1e-3, atol=2e-3, err_msg=name)  # grid_sample rounding
    t_np = _median_ms(lambda: evaluate_residuals(level, stack, T, ab, cfg_np), 5 * repeat)
    t_nb = _median_ms(lambda: evaluate_residuals(level, stack, T, ab, cfg_nb), 5 * repeat)
    t_th = _median_ms(lambda: _torch_residuals(tl, Tt, ab), 5 * repeat)
    print(
        f"kernel ({len(level.points)} points, residuals + Jacobians, same outputs): numpy {t_np:.3f} ms "
        f"(best {t_np.best:.3f}), numba {t_nb:.3f} ms (best {t_nb.best:.3f}), "
        f"torch {t_th:.3f} ms (best {t_th.best:.3f}; {torch.get_num_threads()} threads)"
    )


def _torch_residuals(tl, T, brightness):
    """vo.align.direct.evaluate_residuals in torch, same outputs (bench only)."""
    import torch
    import torch.nn.functional as F

    X, K = tl["X"], tl["K"]
    a, b = brightness
    R, t = T[:3, :3], T[:3, 3]
    Y = X @ R.T + t
    z = Y[:, 2]
    front = z > 0.5 * tl["min_depth"]
    zs = torch.where(front, z, torch.ones_like(z))
    iz = 1 / zs
    u = K[0, 0] * Y[:, 0] * iz + K[0, 2]
    v = K[1, 1] * Y[:, 1] * iz + K[1, 2]
    st = tl["stack"]
    h, w = st.shape[-2:]
    valid = front & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
    grid = torch.stack([2 * u / (w - 1) - 1, 2 * v / (h - 1) - 1], -1)[None, None]
    vals = F.grid_sample(st, grid, align_corners=True)[0, :, 0].T  # (N, 4)
    # all four neighbours need a usable depth: the 2x2 min-pooled depth (per frame) at the same points
    dmin = tl["dmin"]
    gmin = torch.stack([2 * torch.floor(u).clamp(0, w - 2) / (w - 2) - 1, 2 * torch.floor(v).clamp(0, h - 2) / (h - 2) - 1], -1)
    dmin_at = F.grid_sample(dmin, gmin[None, None], mode="nearest", align_corners=True)[0, 0, 0]
    m_photo = valid & tl["ok"]
    r_photo = torch.where(m_photo, vals[:, 0] - (a * tl["I"] + b), torch.zeros_like(z))
    scale = torch.tensor([a] * 6 + [1.0, 1.0])
    J_photo = tl["J"] * scale
    m_geo = valid & (dmin_at > 0)
    dc = vals[:, 1]
    s = dc + zs
    r_geo = torch.where(m_geo, (dc - zs) / s, torch.zeros_like(z))
    inv = 2 / (s * s)
    k = zs * inv
    gu, gv = vals[:, 2], vals[:, 3]
    dr = torch.stack(
        [gu * K[0, 0] * iz * k, gv * K[1, 1] * iz * k, -(gu * K[0, 0] * Y[:, 0] + gv * K[1, 1] * Y[:, 1]) * iz * iz * k - dc * inv],
        1,
    )
    c = dr @ R
    J_geo = torch.cat([c, torch.cross(X, c, dim=1), torch.zeros(len(X), 2)], 1)
    return r_photo, J_photo, r_geo, J_geo


def chain(seq, n_frames: int, method: str, init: str):
    """Frame-to-frame chaining; a failed alignment keeps the initial guess (identity / velocity)."""
    from tqdm import tqdm

    cfg, ocfg = AlignConfig(), Open3DOdometryConfig()
    frames = [seq[0]]
    T_world = [np.eye(4)]
    T_prev_cur_last = np.eye(4)
    fails, times = 0, []
    ref = prepare_reference(frames[0].image, frames[0].depth, frames[0].K, cfg) if method == "direct" else None
    for i in tqdm(range(1, n_frames), desc=f"{method}/{init}", leave=False, mininterval=2.0):
        prev, cur = frames[-1], seq[i]
        guess = T_prev_cur_last if init == "constant_velocity" else np.eye(4)
        t = time.perf_counter()
        if method == "direct":
            r = align_prepared(ref, prepare_frame(cur.image, cur.depth, cur.K, cfg), guess, cfg)
        else:
            r = open3d_align(prev.image, prev.depth, cur.image, cur.depth, cur.K, guess, ocfg)
        times.append(time.perf_counter() - t)
        fails += not r.success
        T_prev_cur_last = r.T_kf_cur
        T_world.append(T_world[-1] @ r.T_kf_cur)
        if method == "direct":
            ref = prepare_reference(cur.image, cur.depth, cur.K, cfg)  # excluded from the timing
        frames = [cur]
    return np.stack(T_world), fails, 1e3 * float(np.median(times))


def bench_chain(data: Path, n_frames: int) -> None:
    seq = open_sequence(data, size=(320, 256))
    n = min(n_frames, len(seq))
    gt = Trajectory(seq.timestamps[:n], seq.gt_poses[:n])
    print(f"\n== frame-to-frame chaining, first {n} frames of {data.name}, 320x256, registered sensor depth ==")
    print("ATE: SE(3) Umeyama alignment, association window 0.02 s; RPE over 10 frames")
    for method in ("direct", "open3d"):
        for init in ("identity", "constant_velocity"):
            T_world, fails, ms = chain(seq, n, method, init)
            m = evaluate_trajectory(Trajectory(seq.timestamps[:n], T_world), gt, align="se3", max_diff=0.02, rpe_delta=10)
            print(
                f"{method:6s} init {init:17s}: ATE rmse {100 * m.ate.rmse:5.2f} cm (mean {100 * m.ate.mean:5.2f}, "
                f"median {100 * m.ate.median:5.2f}, max {100 * m.ate.max:5.2f}) | RPE10 {100 * m.rpe_trans.rmse:5.2f} cm "
                f"{m.rpe_rot_deg.rmse:5.2f} deg | {m.matched} poses | {fails} failed | {ms:5.1f} ms/pair"
            )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--repeat", type=int, default=7)
    p.add_argument("--skip-speed", action="store_true")
    p.add_argument("--skip-chain", action="store_true")
    args = p.parse_args(argv)
    if not args.data.is_dir():
        print(f"bench_align: data folder not found: {args.data}", file=sys.stderr)
        return 2
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, load average "
          f"{', '.join(f'{x:.1f}' for x in os.getloadavg())}")
    if not args.skip_speed:
        bench_speed(args.data, (320, 256), args.repeat)
        bench_speed(args.data, (640, 480), args.repeat)
    if not args.skip_chain:
        bench_chain(args.data, args.frames)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
