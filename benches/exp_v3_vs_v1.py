"""Experiment: does full SC-DepthV3 beat the SC-Depth V1 mode on *dynamic regions* (the paper's claim)?

1. ``scvo synth``-generated dynamic rooms: several training sequences (different seeds, several
   movers) and one held-out sequence (another seed).
2. Pseudo-depth from the synthetic teacher (the generator's simulated single-image depth: unknown
   scale and shift per frame, smooth, noisy, sharp at object boundaries).
3. ``scvo train`` in each mode with the same iterations, seed, resolution and data (V1 ignores the
   pseudo-depth); optional extra modes such as V3 without DRR to isolate the ranking loss.
4. ``scvo eval-depth`` of every last.ckpt (and of the untrained network) on the held-out sequence:
   full-image and dynamic-region AbsRel / δ1 (per-image median scaling, 10 m cap).

Runs are resumable: a mode whose last.ckpt is short of --iterations is continued with --resume, a
finished one is only evaluated. Results go to WORK/results.json and a table on stdout.

    OMP_WAIT_POLICY=PASSIVE .venv/bin/python benches/exp_v3_vs_v1.py --work /work/runs/exp_v3_vs_v1 \\
        --size 128x96 --iterations 1500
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

MODES = {
    "v1": ["--mode", "v1"],
    "v3": ["--mode", "v3"],
    "v3-no-drr": ["--mode", "v3", "--no-drr"],
    "v3-no-lsr": ["--mode", "v3", "--no-lsr"],
    # not the paper's weights: DRR's ranking term 10x stronger (tests "DRR is too weak here")
    "v3-rank1": ["--mode", "v3", "--set", "loss.ranking_weight=1.0"],
    # the paper's weights, but L_R on depth divided by its per-image mean (scale-invariant margin)
    "v3-rank-mean": ["--mode", "v3", "--set", "loss.ranking_depth_normalisation=mean"],
}


def _generate(work: Path, args) -> tuple[list[Path], Path]:
    from sequences.synth import SynthConfig, generate_sequence

    w, h = args.synth_size
    seqs = []
    for seed, frames in [(s, args.frames) for s in args.train_seeds] + [(args.test_seed, args.test_frames)]:
        out = work / "data" / f"synth_s{seed}"
        if not (out / "sequence.yaml").exists():
            cfg = SynthConfig(frames=frames, width=w, height=h, movers=args.movers, seed=seed, fps=args.fps)
            t = time.perf_counter()
            generate_sequence(out, cfg, overwrite=True, progress=False)
            print(f"generated {out} ({frames} frames {w}x{h}, {args.movers} movers, seed {seed}) in "
                  f"{time.perf_counter() - t:.0f} s", flush=True)
        seqs.append(out)
    return seqs[:-1], seqs[-1]


def _train(mode: str, train_seqs: list[Path], work: Path, args) -> tuple[Path, float]:
    from depth.checkpoint import load_checkpoint

    out = work / mode
    last = out / "last.ckpt"
    done = load_checkpoint(last, build=False).extra["iteration"] if last.exists() else 0
    if done >= args.iterations:
        print(f"{mode}: already trained to {done}", flush=True)
        return last, float("nan")
    cmd = [sys.executable, "-m", "scvo", "train", "--out", str(out), "--iterations", str(args.iterations)]
    if done:
        cmd += ["--resume"]
    else:
        cmd += ["--data", *map(str, train_seqs), *MODES[mode], "--size", args.size, "--batch-size", str(args.batch_size),
                "--seed", str(args.seed), "--frame-skip", str(args.frame_skip), "--pseudo-depth", "synthetic",
                "--compute-pseudo-depth", "--val-split", "range", "--val-fraction", str(args.val_fraction),
                "--val-every", str(args.val_every),
                "--checkpoint-every", str(args.checkpoint_every), "--log-every", "25", "--workers", str(args.workers),
                "--threads", str(args.threads), "--cache-dir", str(work / "cache"), "--device", "cpu",
                "--set", "optim.val_batches=8"]
    print("$ " + " ".join(cmd), flush=True)
    t = time.perf_counter()
    with open(out.parent / f"{mode}.log", "a") as log:
        code = subprocess.call(cmd, cwd=REPO, stdout=log, stderr=subprocess.STDOUT)
    if code:
        raise SystemExit(f"{mode}: scvo train exited with {code}; see {out.parent / f'{mode}.log'}")
    return last, time.perf_counter() - t


def _evaluate(model, test_seq: Path, label: str, work: Path, figure: bool) -> dict:
    from sequences import open_sequence
    from training.eval_depth import evaluate_depth, save_figure

    seq = open_sequence(test_seq)
    res = evaluate_depth(model, seq, device="cpu", figure_frames=4 if figure else 0, progress=False)
    if figure:
        save_figure(res, work / f"eval_{label}.png", title=f"{label} on held-out {seq.name}")
    m = res.metrics
    return {"label": label, "abs_rel": m["abs_rel"], "a1": m["a1"], "rms": m["rms"],
            "dynamic_abs_rel": m["dynamic"]["abs_rel"], "dynamic_a1": m["dynamic"]["a1"],
            "static_abs_rel": m["static"]["abs_rel"], "static_a1": m["static"]["a1"],
            "images": m["num_images"], "dynamic_images": m["dynamic"]["num_images"]}


def _teacher_row(test_seq: Path) -> dict:
    """The synthetic teacher itself as a depth prediction (median-scaled per image like the models)."""
    import numpy as np

    from sequences import open_sequence
    from training.depth_metrics import DepthMetricsAccumulator, evaluate_depth_image

    seq = open_sequence(test_seq)
    acc = DepthMetricsAccumulator()
    for i in range(len(seq)):
        f = seq[i]
        pseudo = np.load(test_seq / "pseudo_depth" / f"{seq.frame_id(i)}.npy")
        acc.add(evaluate_depth_image(pseudo, f.depth, max_depth=10.0, dynamic_mask=f.mask), has_mask=True)
    m = acc.summary()
    return {"label": "teacher", "abs_rel": m["abs_rel"], "a1": m["a1"], "rms": m["rms"],
            "dynamic_abs_rel": m["dynamic"]["abs_rel"], "dynamic_a1": m["dynamic"]["a1"],
            "static_abs_rel": m["static"]["abs_rel"], "static_a1": m["static"]["a1"],
            "images": m["num_images"], "dynamic_images": m["dynamic"]["num_images"]}


def diagnose(ckpt_path: Path, test_seq: Path, work: Path, args) -> dict:
    """Why does a model do what it does on movers? On the held-out snippets (no augmentation):
    - M_s vs the true mover mask: share of the lowest-20 % M_s pixels (DRR's "dynamic" set) that lie
      on movers (precision), share of mover pixels in that set (recall), against the movers' share;
    - ordering agreement with GT of point pairs (dynamic-focused pairs as DRR draws them, and random
      pairs), for the prediction and for the teacher, over pairs whose GT depths differ by > 15 %;
    - depth bias on movers and on the static scene: per image the median of (s * pred / GT) over
      mover (static) pixels, s = the image's median scaling as in eval-depth; < 1 means too near.
    """
    import dataclasses

    import numpy as np
    import torch

    from depth.checkpoint import load_checkpoint
    from depth.geometry import pose_vec_to_mat
    from training.data import DataConfig, build_datasets, make_loader
    from training.losses.sampling import dynamic_focused_pairs, gather_pixels, random_pairs
    from training.objective import LossConfig, compute_objective

    ckpt = load_checkpoint(ckpt_path)
    w, h = ckpt.model_config.width, ckpt.model_config.height
    dcfg = DataConfig(sequences=[str(test_seq)], width=w, height=h, frame_skip=args.frame_skip, num_workers=0,
                      cache_dir=str(work / "cache"))
    dcfg.augment.enabled = False
    dcfg.static_filter.measure = "none"
    dcfg.pseudo_depth.teacher = "synthetic"
    dcfg.pseudo_depth.compute_missing = True
    splits = build_datasets(dcfg, require_pseudo_depth=True, progress=False)
    # in-sample: these are the snippets the checkpoint trained on, with their ground truth
    loader = make_loader(splits.train.with_ground_truth(), 4, shuffle=False, num_workers=0, drop_last=False)
    loss_cfg = dataclasses.replace(LossConfig(mode="v3"), num_scales=1)
    dn, pn = ckpt.depth_net.eval(), ckpt.pose_net.eval()
    g = torch.Generator().manual_seed(0)
    stats = {"precision": [], "recall": [], "mover_share": [], "pred_dyn": [], "teacher_dyn": [], "pred_rand": [],
             "teacher_rand": [], "dyn_pairs_on_movers": [], "mover_bias": [], "static_bias": []}
    with torch.no_grad():
        for batch in loader:
            tgt, refs = batch["tgt"], [batch["refs"][:, i] for i in range(2)]
            b = tgt.shape[0]
            depth = dn(torch.cat([tgt, *refs]))
            T = pose_vec_to_mat(pn(torch.cat([tgt, tgt, *refs]), torch.cat([*refs, tgt, tgt])))
            out = compute_objective(tgt, refs, batch["K"], depth[:b], [depth[b:2 * b], depth[2 * b:]],
                                    [T[:b], T[b:2 * b]], [T[2 * b:3 * b], T[3 * b:]], batch["pseudo_depth"], loss_cfg, g)
            ms = out.self_discovered_mask
            gt, mover = batch["depth_gt"], batch["mask"] > 0.5
            valid = gt > 0.1
            n = h * w
            k = int(0.2 * n)
            low = torch.zeros(b, n, dtype=torch.bool)
            low.scatter_(1, torch.sort(ms.reshape(b, n), 1).indices[:, :k], True)
            mv = (mover & valid).reshape(b, n)
            stats["precision"] += ((low & mv).sum(1) / k).tolist()
            stats["recall"] += ((low & mv).sum(1) / mv.sum(1).clamp(min=1)).tolist()
            stats["mover_share"] += (mv.sum(1) / n).tolist()
            for i in range(b):
                v, mi = valid[i, 0], mover[i, 0]
                if (v & mi).any() and (v & ~mi).any():
                    pred = depth[i, 0] * gt[i, 0][v].median() / depth[i, 0][v].median()
                    rel = pred / gt[i, 0].clamp(min=1e-6)
                    stats["mover_bias"].append(float(rel[v & mi].median()))
                    stats["static_bias"].append(float(rel[v & ~mi].median()))
            for name, pairs in (("dyn", dynamic_focused_pairs(ms, 0.2, None, g)), ("rand", random_pairs(b, n, 4000, g))):
                g0, g1 = gather_pixels(gt, pairs.idx0)[:, 0], gather_pixels(gt, pairs.idx1)[:, 0]
                ok = (g0 > 0.1) & (g1 > 0.1)
                ratio = torch.where(ok, g0 / g1.clamp(min=1e-6), torch.ones_like(g0))
                clear = ok & ((ratio > 1.15) | (ratio < 1 / 1.15))
                truth = torch.sign(g0 - g1)
                for who, x in (("pred", depth[:b]), ("teacher", batch["pseudo_depth"])):
                    s = torch.sign(gather_pixels(x, pairs.idx0)[:, 0] - gather_pixels(x, pairs.idx1)[:, 0])
                    stats[f"{who}_{name}"].append(float(((s == truth) & clear).sum() / clear.sum().clamp(min=1)))
                if name == "dyn":
                    m0 = gather_pixels(mover.float(), pairs.idx0)[:, 0] > 0.5
                    stats["dyn_pairs_on_movers"].append(float(m0.float().mean()))
    return {k: float(np.mean(v)) for k, v in stats.items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", default="/work/runs/exp_v3_vs_v1", help="data, runs and results (outside the repo)")
    p.add_argument("--size", default="128x96", help="training resolution")
    p.add_argument("--iterations", type=int, default=1500)
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--modes", nargs="+", default=["v1", "v3"], choices=list(MODES))
    p.add_argument("--train-seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--test-seed", type=int, default=10)
    p.add_argument("--frames", type=int, default=200)
    p.add_argument("--test-frames", type=int, default=90)
    p.add_argument("--movers", type=int, default=3)
    p.add_argument("--fps", type=float, default=15.0)
    p.add_argument("--synth-size", default="192x144", help="rendered frame size")
    p.add_argument("--frame-skip", type=int, default=2)
    p.add_argument("--val-every", type=int, default=250)
    p.add_argument("--val-fraction", type=float, default=0.1, help="last share of each training sequence for validation")
    p.add_argument("--checkpoint-every", type=int, default=250)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--eval-only", action="store_true", help="evaluate what is trained, train nothing")
    p.add_argument("--diagnose", action="store_true", help="also measure M_s vs movers and pair orderings")
    args = p.parse_args()
    from scvo.cli._common import parse_size

    args.synth_size = parse_size(args.synth_size)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    train_seqs, test_seq = _generate(work, args)

    import torch

    from depth import DepthNet, ModelConfig

    w, h = parse_size(args.size)
    rows, walls = [], {}
    torch.manual_seed(args.seed)
    rows.append(_evaluate(DepthNet(ModelConfig(width=w, height=h)).eval(), test_seq, "untrained", work, False))
    for mode in args.modes:
        if args.eval_only:
            ckpt = work / mode / "last.ckpt"
            if not ckpt.exists():
                continue
        else:
            ckpt, walls[mode] = _train(mode, train_seqs, work, args)
        from depth.checkpoint import load_checkpoint

        c = load_checkpoint(ckpt)
        row = _evaluate(c, test_seq, mode, work, True)
        row["iterations"] = c.extra["iteration"]
        row["train_wall_s"] = c.extra["elapsed_s"]
        rows.append(row)
    rows.insert(1, _teacher_row(test_seq))
    diagnostics = {}
    if args.diagnose:
        for mode in args.modes:
            if (work / mode / "last.ckpt").exists():
                diagnostics[mode] = diagnose(work / mode / "last.ckpt", test_seq, work, args)
    (work / "results.json").write_text(json.dumps({"args": {k: (list(v) if isinstance(v, tuple) else v)
                                                           for k, v in vars(args).items()}, "rows": rows,
                                                "diagnostics": diagnostics}, indent=2))
    print(f"\nheld-out {test_seq.name}: {rows[0]['images']} frames ({rows[0]['dynamic_images']} with movers), "
          f"training {args.size}, batch {args.batch_size}, seed {args.seed}, frame skip {args.frame_skip}")
    print(f"{'model':<10} {'iters':>6} {'train min':>9} {'AbsRel':>7} {'δ1':>6} {'dyn AbsRel':>10} {'dyn δ1':>7} "
          f"{'stat AbsRel':>11} {'stat δ1':>7}")
    for r in rows:
        it = r.get("iterations", 0)
        wall = r.get("train_wall_s", 0) / 60
        print(f"{r['label']:<10} {it:>6} {wall:>9.1f} {r['abs_rel']:7.4f} {r['a1']:6.3f} {r['dynamic_abs_rel']:10.4f} "
              f"{r['dynamic_a1']:7.3f} {r['static_abs_rel']:11.4f} {r['static_a1']:7.3f}")
    if diagnostics:
        print("\ndiagnostics on the held-out snippets (lowest 20 % of M_s = DRR's dynamic set):")
        print(f"{'model':<10} {'mover share':>11} {'M_s prec':>8} {'M_s recall':>10} {'DRR pairs on movers':>19} "
              f"{'order ok (DRR pairs) pred/teacher':>33} {'order ok (random) pred/teacher':>30} "
              f"{'pred/GT movers':>14} {'pred/GT static':>14}")
        for mode, d in diagnostics.items():
            print(f"{mode:<10} {d['mover_share']:11.3f} {d['precision']:8.3f} {d['recall']:10.3f} "
                  f"{d['dyn_pairs_on_movers']:19.3f} {d['pred_dyn']:>21.3f}/{d['teacher_dyn']:.3f} "
                  f"{d['pred_rand']:>24.3f}/{d['teacher_rand']:.3f} {d['mover_bias']:14.3f} {d['static_bias']:14.3f}")


if __name__ == "__main__":
    main()
