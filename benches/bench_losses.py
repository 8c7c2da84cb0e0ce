"""Forward + backward time of the training objective at the training size (CPU).

    .venv/bin/python benches/bench_losses.py                      # 320x256, batch 4, 2 refs, 2 threads
    .venv/bin/python benches/bench_losses.py --size 416x128 --batch 8 --threads 1

Prints the median time of ``compute_objective`` + ``backward()`` for the full V3 objective, the V1
objective (the ratio baseline), V3 without monitoring the inactive smoothness term, and a few ablation
configs; then the parts of V3 on their own (view synthesis, normals, ranking, relative normal and
their samplers) and our box-window SSIM against ``kornia.metrics.ssim`` (Gaussian window, a
different function; timed for reference). Inputs are real 7-Scenes frames when the shared data is
there (so edge sampling sees real edges), random images otherwise; depths and poses are leaf
tensors that require grad, as network outputs would. On a shared machine the figures are noisy:
compare ratios from the same run.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def _median_ms(fn, warmup: int, runs: int) -> tuple[float, float]:
    """Median wall time and median process CPU time (all threads) in ms; CPU time is the steadier
    of the two when other jobs share the machine."""
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(runs):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return 1000 * statistics.median(wall), 1000 * statistics.median(cpu)


def _images(batch: int, frames: int, width: int, height: int):
    import numpy as np
    import torch

    data = Path(os.environ.get("SCVO_SHARED_DATA", REPO.parent / "shared" / "data")) / "7scenes_redkitchen_0-499"
    if not (data / "rgb.txt").is_file():
        gen = torch.Generator().manual_seed(0)
        return torch.rand(frames * batch, 3, height, width, generator=gen), "random images"
    import cv2

    paths = [line.split()[1] for line in (data / "rgb.txt").read_text().splitlines() if line and not line.startswith("#")]
    imgs = []
    for i in range(frames * batch):
        img = cv2.imread(str(data / paths[(i * 7) % len(paths)]))[:, :, ::-1]
        img = cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA).astype(np.float32) / 255
        imgs.append(torch.from_numpy(img.copy()).permute(2, 0, 1))
    return torch.stack(imgs), "7-Scenes frames"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", default="320x256", help="W x H (default 320x256)")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--refs", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    width, height = (int(x) for x in args.size.lower().split("x"))

    import torch

    from depth import geometry as g
    from training.losses import (
        dynamic_focused_pairs, edge_guided_pairs, normal_matching_loss, photo_geometry_losses, prepare_images,
        relative_normal_loss, ssim_map,
    )
    from training.objective import LossConfig, compute_objective

    torch.set_num_threads(args.threads)
    b, r = args.batch, args.refs
    imgs, source = _images(b, r + 1, width, height)
    tgt, refs = imgs[:b], [imgs[(i + 1) * b : (i + 2) * b] for i in range(r)]
    gen = torch.Generator().manual_seed(0)
    K = torch.tensor([[0.9 * width, 0, width / 2 - 0.5], [0, 0.9 * width, height / 2 - 0.5], [0, 0, 1]]).expand(b, 3, 3)
    depth_tgt = (torch.rand(b, 1, height, width, generator=gen) * 2 + 1).requires_grad_()
    depth_refs = [(torch.rand(b, 1, height, width, generator=gen) * 2 + 1).requires_grad_() for _ in range(r)]
    vecs = [(torch.randn(b, 6, generator=gen) * 0.02).requires_grad_() for _ in range(r)]
    vecs_inv = [(torch.randn(b, 6, generator=gen) * 0.02).requires_grad_() for _ in range(r)]
    pseudo = torch.rand(b, 1, height, width, generator=gen) * 3 + 0.5
    leaves = [depth_tgt, *depth_refs, *vecs, *vecs_inv]

    def step(cfg):
        def run():
            for t in leaves:
                t.grad = None
            out = compute_objective(
                tgt, refs, K, depth_tgt, depth_refs, [g.pose_vec_to_mat(v) for v in vecs],
                [g.pose_vec_to_mat(v) for v in vecs_inv], pseudo, cfg, torch.Generator().manual_seed(1),
            )
            out.total.backward()
        return run

    print(f"compute_objective + backward, {width}x{height}, batch {b}, {r} refs, {args.threads} threads, {source}")
    print(f"median of {args.runs} runs after {args.warmup} warm-up (noisy on a shared machine)")
    configs = [
        ("V1 (baseline)", LossConfig(mode="v1", monitor_inactive_terms=False)),
        ("V3 full", LossConfig()),
        ("V3 full, inactive terms not monitored", LossConfig(monitor_inactive_terms=False)),
        ("V3 no DRR", LossConfig(drr=False, monitor_inactive_terms=False)),
        ("V3 no LSR", LossConfig(lsr=False, monitor_inactive_terms=False)),
        ("V3 random DRR sampling", LossConfig(drr_random_sampling=True, monitor_inactive_terms=False)),
    ]
    base = None
    print(f"  {'':42s} {'wall':>8s}      {'cpu':>8s}")
    for name, cfg in configs:
        wall, cpu = _median_ms(step(cfg), args.warmup, args.runs)
        base = base or (wall, cpu)
        print(f"  {name:42s} {wall:8.1f} ms   {cpu:8.1f} ms   x{wall / base[0]:4.2f} (cpu x{cpu / base[1]:4.2f}) of V1")

    # scvo's objective against the plain reference (benches/reference), interleaved run by run
    from benches.reference import reference_objective

    def ref_step(cfg):
        def run():
            for t in leaves:
                t.grad = None
            total, _ = reference_objective(
                tgt, refs, K, depth_tgt, depth_refs, [g.pose_vec_to_mat(v) for v in vecs],
                [g.pose_vec_to_mat(v) for v in vecs_inv], pseudo if cfg.mode == "v3" else None, cfg,
                torch.Generator().manual_seed(1),
            )
            total.backward()
        return run

    print("scvo objective vs the plain reference objective (benches/reference), interleaved, forward + backward")
    for mode in ("v3", "v1"):
        cfg = LossConfig(mode=mode)
        fns = {"scvo": step(cfg), "reference": ref_step(cfg)}
        res = {k: ([], []) for k in fns}
        for fn in fns.values():
            for _ in range(args.warmup):
                fn()
        for _ in range(args.runs):
            for k, fn in fns.items():
                t, c = time.perf_counter(), time.process_time()
                fn()
                res[k][0].append(1000 * (time.perf_counter() - t))
                res[k][1].append(1000 * (time.process_time() - c))
        (sw, sc), (rw, rc) = ((statistics.median(a), statistics.median(b)) for a, b in res.values())
        print(f"  {mode.upper()}: scvo {sw:8.1f} ms (cpu {sc:8.1f}), reference {rw:8.1f} ms (cpu {rc:8.1f}): "
              f"scvo / reference = {sw / rw:.2f} wall, {sc / rc:.2f} cpu")

    print("parts of V3 (forward + backward where there is a gradient)")
    cfg = LossConfig()
    T = [g.pose_vec_to_mat(v.detach()) for v in vecs]
    Ti = [g.pose_vec_to_mat(v.detach()) for v in vecs_inv]

    def view_synthesis():
        images = prepare_images(tgt, refs, cfg.photo_l1_weight, cfg.ssim_window, cfg.use_automask)
        out = photo_geometry_losses(images, K, depth_tgt, depth_refs, T, Ti)
        (out.photo + out.geometry).backward()
        return out

    pg = view_synthesis()
    normals_pseudo = g.depth_to_normals(pseudo, K)

    def normals():
        n = g.depth_to_normals(depth_tgt, K)
        normal_matching_loss(n, normals_pseudo).backward()

    def rank_sampling():
        dynamic_focused_pairs(pg.self_discovered_mask, 0.2, None, torch.Generator().manual_seed(0))

    def edge_sampling():
        edge_guided_pairs(tgt, cfg.ern_num_anchors, generator=torch.Generator().manual_seed(0))

    pairs = edge_guided_pairs(tgt, cfg.ern_num_anchors, generator=torch.Generator().manual_seed(0))

    def relative():
        n = g.depth_to_normals(depth_tgt, K)
        relative_normal_loss(n, normals_pseudo, pairs).backward()

    for name, fn in [
        ("view synthesis: L_P + L_G, 2R directions", view_synthesis), ("normals + L_N", normals),
        ("dynamic-focused sampling", rank_sampling), ("edge-guided sampling", edge_sampling),
        ("normals + L_ERN (given pairs)", relative),
    ]:
        wall, cpu = _median_ms(fn, args.warmup, args.runs)
        print(f"  {name:42s} {wall:8.1f} ms   {cpu:8.1f} ms")

    print(f"SSIM map of {2 * r * b}x3x{height}x{width} (forward only)")
    x = imgs.repeat(2, 1, 1, 1)[: 2 * r * b]  # as many images as directions
    y = x.flip(0)
    from kornia.metrics import ssim as kornia_ssim

    with torch.no_grad():
        for name, fn in [("ours (3x3 box, reflect)", lambda: ssim_map(x, y, 3)),
                         ("kornia.metrics.ssim (3x3 Gaussian)", lambda: kornia_ssim(x, y, 3))]:
            wall, cpu = _median_ms(fn, args.warmup, args.runs)
            print(f"  {name:42s} {wall:8.1f} ms   {cpu:8.1f} ms")
    print("SSIM map forward + backward (the training case)")
    y_grad = y.clone().requires_grad_()

    def ours_fb():
        y_grad.grad = None
        ssim_map(x, y_grad, 3).mean().backward()

    def kornia_fb():
        y_grad.grad = None
        kornia_ssim(x, y_grad, 3).mean().backward()

    for name, fn in [("ours (3x3 box, reflect)", ours_fb), ("kornia.metrics.ssim (3x3 Gaussian)", kornia_fb)]:
        wall, cpu = _median_ms(fn, args.warmup, args.runs)
        print(f"  {name:42s} {wall:8.1f} ms   {cpu:8.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
