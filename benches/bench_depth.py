"""CPU latency of DepthNet and PoseNet: scvo's inference rewrites against the plain reference networks
(benches/reference: sc_depth_pl-style eager float32 NCHW modules with separate BatchNorm and
ReflectionPad2d layers), as same-run ratios.

    .venv/bin/python benches/bench_depth.py                 # 320x256, batch 1, interleaved, 2 threads
    .venv/bin/python benches/bench_depth.py --sizes 320x256,416x128 --batches 1,4 --variants reference,eager,fused_cl,bf16
    .venv/bin/python benches/bench_depth.py --isolated      # one subprocess per variant, with peak RSS

Variants: reference (benches.reference.RefDepthNet / RefPoseNet with the same weights), eager (plain
eval scvo model), channels_last, fused (conv+BN folded), fused_cl (both: the DepthPredictor default),
bf16 (fused_cl under bfloat16 autocast: fast only with AMX / AVX512-BF16; not bit-exact), onnxruntime
(the `scvo export` graph), openvino / openvino_int8 (``depth.openvino_backend``: OpenVINO's CPU plugin
in float32, or with the encoders quantised to int8 by NNCF, calibrated here on random frames: speed
does not depend on the values), compile (fused_cl compiled by Inductor with freezing,
``depth.inference_opt.compile_for_inference``; its "1st call s" is the compilation), and predictor
/ predictor_ort / predictor_ov_int8 (DepthPredictor end to end on 640x480 uint8 frames: resize in,
network, resize out; torch fused_cl / onnxruntime float32, openvino int8).

By default all variants are timed round-robin in one process (``--interleave``, on), so that load
from other processes hits them alike: fair ratios on a shared machine; medians over ``--runs``
rounds after ``--warmup``, per frame (batch latency / batch), wall and process CPU time. The depth
difference of each variant against the reference (mean relative, same input) is printed too.
``--isolated`` instead runs each (network, variant) in a fresh subprocess and also reports the
process's peak RSS per shape. Random init weights: speed does not depend on the values.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
VARIANTS = ("reference", "eager", "channels_last", "fused", "fused_cl", "bf16", "onnxruntime", "openvino", "openvino_int8",
            "compile", "predictor", "predictor_ort", "predictor_ov_int8")
DEFAULT_VARIANTS = ("reference", "eager", "fused_cl", "openvino", "openvino_int8", "compile", "predictor")


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _median_min_ms(fn, warmup: int, runs: int) -> tuple[float, float]:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    times.sort()
    return 1000.0 * times[len(times) // 2], 1000.0 * times[0]


def _make_call(net, net_name: str, variant: str, cfg, batch: int, threads: int):
    """A zero-argument callable running ``variant`` of ``net`` on a random batch."""
    import contextlib
    import tempfile

    import numpy as np
    import torch

    from depth import DepthNet, DepthPredictor
    from depth.inference_opt import fuse_conv_bn, optimize_for_inference, to_channels_last

    h, w = cfg.height, cfg.width
    gen = torch.Generator().manual_seed(batch)
    x, y = torch.rand(batch, 3, h, w, generator=gen), torch.rand(batch, 3, h, w, generator=gen)
    if variant == "onnxruntime":
        import onnxruntime as ort

        from depth.export import export_models, pose_path_for

        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "m.onnx"
            pair = (net, None) if net_name == "depth" else (DepthNet(cfg).eval(), net)
            export_models(pair, out, verify=False)
            so = ort.SessionOptions()
            so.intra_op_num_threads = threads
            so.inter_op_num_threads = 1
            path = out if net_name == "depth" else pose_path_for(out)
            sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        feeds = {"image": x.numpy()} if net_name == "depth" else {"img_tgt": x.numpy(), "img_ref": y.numpy()}
        return lambda: sess.run(None, feeds)
    if variant in ("openvino", "openvino_int8"):
        from depth.openvino_backend import OpenVinoNets

        # int8: calibrated on 8 random frames (speed does not depend on the values; the depth
        # agreement on real frames is tests/depth/test_openvino_backend.py's)
        cal = torch.rand(8, 3, h, w, generator=gen) if variant == "openvino_int8" else None
        pair = (net, None) if net_name == "depth" else (DepthNet(cfg).eval(), net)
        nets = OpenVinoNets(*pair, threads=threads, precision="int8" if cal is not None else "float32", calibration=cal)
        return (lambda: nets.depth(x)[0]) if net_name == "depth" else (lambda: nets.pose(x, y))
    if variant in ("predictor", "predictor_ort", "predictor_ov_int8"):
        frames = np.random.default_rng(0).integers(0, 256, (batch, 480, 640, 3), dtype=np.uint8)
        backend = {"predictor": "torch", "predictor_ort": "onnxruntime", "predictor_ov_int8": "openvino"}[variant]
        extra = {"precision": "int8", "calibration": frames} if variant == "predictor_ov_int8" else {}
        if variant == "predictor_ov_int8" and batch < 2:
            extra["calibration"] = np.concatenate([frames, frames[:, ::-1]])
        pred = DepthPredictor((net, None) if net_name == "depth" else (DepthNet(cfg), net), device="cpu",
                              threads=threads, backend=backend, **extra)
        if net_name == "depth":
            return lambda: pred.predict_depth(frames)
        return lambda: pred.predict_poses(frames, frames[::-1])

    ctx = contextlib.nullcontext
    if variant == "reference":
        from benches.reference import RefDepthNet, RefPoseNet, load_scvo_weights

        model = load_scvo_weights(RefDepthNet(cfg.num_scales) if net_name == "depth" else RefPoseNet(), net).eval()
    elif variant == "eager":
        model = net
    elif variant == "channels_last":
        model = to_channels_last(copy.deepcopy(net))
    elif variant == "fused":
        model = fuse_conv_bn(net)
    elif variant in ("fused_cl", "bf16", "compile"):
        model = optimize_for_inference(net)
        if variant == "compile":
            from depth.inference_opt import compile_for_inference

            model = compile_for_inference(model)
        if variant == "bf16":
            ctx = lambda: torch.autocast("cpu", dtype=torch.bfloat16)  # noqa: E731
    else:
        raise ValueError(f"unknown variant {variant!r}")
    if variant in ("channels_last", "fused_cl", "bf16", "compile"):
        x, y = (t.contiguous(memory_format=torch.channels_last) for t in (x, y))

    def call():
        with torch.inference_mode(), ctx():
            return model(x) if net_name == "depth" else model(x, y)

    return call


def _setup(threads: int):
    import warnings

    import torch

    sys.path.insert(0, str(REPO))
    warnings.filterwarnings("ignore")
    torch.set_num_threads(threads)
    torch.manual_seed(0)


def _build(net_name: str, w: int, h: int):
    from depth import DepthNet, ModelConfig, PoseNet

    cfg = ModelConfig(width=w, height=h)
    return (DepthNet(cfg) if net_name == "depth" else PoseNet(cfg)).eval(), cfg


def worker(net_name: str, variant: str, shapes: list, threads: int, warmup: int, runs: int) -> None:
    """One (network, variant) in this fresh process: one JSON line per (W, H, batch), with peak RSS."""
    _setup(threads)
    base_rss = _rss_mib()
    for w, h, batch in shapes:
        net, cfg = _build(net_name, w, h)
        call = _make_call(net, net_name, variant, cfg, batch, threads)
        t0 = time.perf_counter()
        call()  # first call (compile / ORT session warm-up) timed separately
        first_s = time.perf_counter() - t0
        ms, ms_min = _median_min_ms(call, warmup, runs)
        print(json.dumps({
            "net": net_name, "variant": variant, "w": w, "h": h, "batch": batch,
            "ms_per_frame": ms / batch, "ms_per_batch": ms, "min_ms_per_frame": ms_min / batch,
            "first_call_s": first_s, "peak_rss_mib": _rss_mib(), "base_rss_mib": base_rss,
        }), flush=True)


def _depth_of(out):
    """The depth tensor of a depth call's output (module, ORT) or None (predictor: another input)."""
    import numpy as np
    import torch

    if isinstance(out, torch.Tensor):
        return out.detach().float()
    if isinstance(out, list) and out and isinstance(out[0], np.ndarray):  # onnxruntime: [depth, descriptor]
        return torch.from_numpy(out[0]).float()
    return None


def interleaved(nets: list, variants: list, shapes: list, threads: int, warmup: int, runs: int) -> list:
    """All (network, variant) calls of a shape in one process, timed round-robin, so each sees the
    same load from other processes (fair ratios on a busy machine). No per-variant peak memory."""
    _setup(threads)
    rows = []
    for w, h, batch in shapes:
        calls, first, depth_diff = {}, {}, {}
        for net_name in nets:
            net, cfg = _build(net_name, w, h)
            ref_depth = None
            for v in variants:
                call = calls[(net_name, v)] = _make_call(net, net_name, v, cfg, batch, threads)
                t0 = time.perf_counter()
                out = call()
                first[(net_name, v)] = time.perf_counter() - t0
                d = _depth_of(out) if net_name == "depth" else None
                if d is not None and v == "reference":
                    ref_depth = d
                elif d is not None and ref_depth is not None and d.shape == ref_depth.shape:
                    depth_diff[v] = float(((d - ref_depth).abs() / ref_depth).mean())
                for _ in range(warmup):
                    call()
        times = {k: [] for k in calls}
        cpu = {k: [] for k in calls}
        keys = list(calls)
        for r in range(runs):
            for k in keys[r % len(keys):] + keys[:r % len(keys)]:  # rotate: nobody always goes first
                t0, c0 = time.perf_counter(), time.process_time()
                calls[k]()
                times[k].append(time.perf_counter() - t0)
                cpu[k].append(time.process_time() - c0)
        for (net_name, v) in keys:
            t, c = sorted(times[(net_name, v)]), sorted(cpu[(net_name, v)])
            ms, ms_min, cpu_ms = 1000 * t[len(t) // 2], 1000 * t[0], 1000 * c[len(c) // 2]
            rows.append({
                "net": net_name, "variant": v, "w": w, "h": h, "batch": batch,
                "ms_per_frame": ms / batch, "ms_per_batch": ms, "min_ms_per_frame": ms_min / batch,
                "cpu_ms_per_frame": cpu_ms / batch, "first_call_s": first[(net_name, v)],
                "peak_rss_mib": float("nan"), "base_rss_mib": float("nan"),
                "depth_rel_diff": depth_diff.get(v, float("nan")) if net_name == "depth" else float("nan"),
            })
        print(f"  done {w}x{h} batch {batch}", file=sys.stderr, flush=True)
    return rows


def _parse_size(text: str) -> tuple[int, int]:
    w, h = text.lower().split("x")
    return int(w), int(h)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="320x256", help="comma-separated WxH list")
    ap.add_argument("--batches", default="1", help="comma-separated batch sizes")
    ap.add_argument("--variants", default=",".join(DEFAULT_VARIANTS), help=f"subset of {','.join(VARIANTS)}")
    ap.add_argument("--compile", action="store_true", help="add the compile variant (in the defaults already)")
    ap.add_argument("--nets", default="depth,pose")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--json", metavar="FILE", help="also write all rows as JSON")
    ap.add_argument("--omp-wait-policy", choices=("inherit", "PASSIVE", "ACTIVE"), default="PASSIVE",
                    help="OMP_WAIT_POLICY for torch's OpenMP threads (PASSIVE: no spinning; far faster when "
                         "other processes compete for the cores)")
    ap.add_argument("--isolated", action="store_true",
                    help="one fresh subprocess per (network, variant), with its peak RSS (default: interleaved in one process)")
    ap.add_argument("--worker", nargs=3, metavar=("NET", "VARIANT", "SHAPES"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        net, variant, shapes = args.worker
        worker(net, variant, json.loads(shapes), args.threads, args.warmup, args.runs)
        return 0

    sizes = [_parse_size(s) for s in args.sizes.split(",")]
    batches = [int(b) for b in args.batches.split(",")]
    variants = [v for v in args.variants.split(",") if v]
    if args.compile and "compile" not in variants:
        variants.append("compile")
    unknown = set(variants) - set(VARIANTS)
    if unknown:
        ap.error(f"unknown variants: {', '.join(sorted(unknown))}")
    shapes = sorted(((w, h, b) for (w, h) in sizes for b in batches), key=lambda s: s[0] * s[1] * s[2])

    try:
        from tqdm import tqdm
    except ImportError:  # the bench also runs without the package's extras
        tqdm = lambda it, **k: it  # noqa: E731
    rows = []
    jobs = [(n, v) for n in args.nets.split(",") for v in variants]
    if args.omp_wait_policy != "inherit":  # before torch is imported here or in a worker
        os.environ["OMP_WAIT_POLICY"] = args.omp_wait_policy
    print(f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', '(unset: libgomp default, spinning)')}", file=sys.stderr)
    if not args.isolated:
        rows = interleaved(args.nets.split(","), variants, shapes, args.threads, args.warmup, args.runs)
        jobs = []
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads)}
    for net, variant in tqdm(jobs, desc="bench", unit="config"):
        cmd = [sys.executable, __file__, "--threads", str(args.threads), "--warmup", str(args.warmup),
               "--runs", str(args.runs), "--worker", net, variant, json.dumps(shapes)]
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO)
        if proc.returncode != 0:
            print(f"[{net}/{variant}] failed:\n{proc.stderr[-2000:]}", file=sys.stderr)
            continue
        rows += [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]

    mode = "isolated subprocesses" if args.isolated else "interleaved in one process"
    print(f"\nper-frame latency, median of {args.runs} runs ({mode}), {args.threads} threads, "
          f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')}, load average {os.getloadavg()[0]:.1f} "
          f"(x ref = variant / reference; < 1 is faster)")
    ref = {(r["net"], r["w"], r["h"], r["batch"]): r for r in rows if r["variant"] == "reference"}
    print(f"{'net':5} {'size':>8} {'batch':>5} {'variant':>13} {'ms/frame':>9} {'x ref':>6} {'min ms':>7} "
          f"{'CPU ms':>7} {'CPU x ref':>9} {'depth vs ref':>12} {'peak RSS MiB':>12} {'1st call s':>10}")
    nan = float("nan")
    for r in sorted(rows, key=lambda r: (r["net"], r["w"] * r["h"], r["batch"], VARIANTS.index(r["variant"]))):
        base = ref.get((r["net"], r["w"], r["h"], r["batch"]))
        ratio = r["ms_per_frame"] / base["ms_per_frame"] if base else nan
        cpu_ms = r.get("cpu_ms_per_frame", nan)
        cratio = cpu_ms / base.get("cpu_ms_per_frame", nan) if base else nan
        diff = r.get("depth_rel_diff", nan)
        size = f"{r['w']}x{r['h']}"
        print(f"{r['net']:5} {size:>8} {r['batch']:>5} {r['variant']:>13} {r['ms_per_frame']:9.1f} {ratio:6.2f} "
              f"{r['min_ms_per_frame']:7.1f} {cpu_ms:7.1f} {cratio:9.2f} {100 * diff:11.4f}% "
              f"{r['peak_rss_mib']:12.0f} {r['first_call_s']:10.2f}")

    print("\nDepthNet + PoseNet per frame (target: <= 0.45x the reference):")
    for (w, h) in sizes:
        for batch in batches:
            pick = {(r["net"], r["variant"]): r for r in rows if (r["w"], r["h"], r["batch"]) == (w, h, batch)}
            if ("depth", "reference") not in pick or ("pose", "reference") not in pick:
                continue
            base = pick[("depth", "reference")]["ms_per_frame"] + pick[("pose", "reference")]["ms_per_frame"]
            cbase = pick[("depth", "reference")].get("cpu_ms_per_frame", nan) + pick[("pose", "reference")].get("cpu_ms_per_frame", nan)
            for variant in variants:
                d, p = pick.get(("depth", variant)), pick.get(("pose", variant))
                if d and p:
                    total = d["ms_per_frame"] + p["ms_per_frame"]
                    ctotal = d.get("cpu_ms_per_frame", nan) + p.get("cpu_ms_per_frame", nan)
                    print(f"  {w}x{h} batch {batch} {variant:>13}: {total:7.1f} ms = {total / base:.2f}x reference "
                          f"(CPU time {ctotal / cbase:.2f}x){'  <- meets the target' if total / base <= 0.45 else ''}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
