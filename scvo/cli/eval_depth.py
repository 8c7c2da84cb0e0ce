"""Evaluate a trained depth network against a sequence's ground-truth depth.

Metrics (SC-DepthV3's eval_depth.py protocol): AbsRel, SqRel, RMS, RMSlog, δ<1.25, δ<1.25², δ<1.25³
(JSON keys abs_rel sq_rel rms rms_log a1 a2 a3), per-image median scaling, valid GT in
(0.1 m, cap), the prediction upsampled to the GT resolution, the mean over images. When the sequence
has moving-object masks (scvo synth writes them) the same metrics are given for the dynamic and the
static pixels ("dynamic" / "static" objects in JSON), after the same image-wide scaling.
Cap: 80 m for KITTI, 200 m for DDAD, else 10 m (indoor); --max-depth overrides.

Examples:
  scvo eval-depth runs/7scenes/best.ckpt ../shared/data/7scenes_redkitchen_0-499 --frames 400:500 --figure depth.png
  scvo eval-depth runs/synth/last.ckpt data/synth_b --json --output metrics.json
"""

from __future__ import annotations

import argparse

from scvo.cli._common import add_sequence_arguments, sequence_options

NAME = "eval-depth"
HELP = "depth metrics (AbsRel, δ1, ..., static/dynamic split) of a checkpoint on a sequence with GT depth"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("checkpoint", metavar="CKPT", help="a scvo checkpoint (scvo train writes last.ckpt / best.ckpt)")
    parser.add_argument("sequence", metavar="SEQ", help="sequence folder with ground-truth depth")
    parser.add_argument("--json", action="store_true", help="print the metrics as JSON instead of a table")
    parser.add_argument("--output", metavar="FILE.json", help="also write the metrics (and per-frame rows) to FILE.json")
    parser.add_argument("--figure", metavar="FILE.png", help="save image / prediction / GT / error for a few frames")
    parser.add_argument("--figure-frames", type=int, default=4, metavar="N", help="frames in the figure (default 4)")
    parser.add_argument("--max-depth", type=float, metavar="M", help="depth cap in metres (default: by dataset)")
    parser.add_argument("--min-depth", type=float, default=None, metavar="M", help="minimum valid GT depth (default 0.1)")
    parser.add_argument("--frames", metavar="A:B[:S]|i,j,..", help="frames to evaluate (default all)")
    parser.add_argument("--device", default="auto", help="cpu, cuda or auto (default)")
    parser.add_argument("--batch-size", type=int, default=8, metavar="N", help="frames per network call (default 8)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_sequence_arguments(parser)


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from scvo.cli._common import check_device, check_output_file, require_checkpoint_path, require_sequence_path

    # what can be checked without torch, first (an error answers at once)
    require_checkpoint_path(args.checkpoint)
    require_sequence_path(args.sequence)
    check_device(args.device)
    for option, value in (("--output", args.output), ("--figure", args.figure)):
        if value:
            check_output_file(value, option)
    if args.batch_size < 1:
        raise ValueError(f"--batch-size must be >= 1, got {args.batch_size}")

    from depth.checkpoint import load_checkpoint
    from sequences import open_sequence
    from training.depth_metrics import MIN_DEPTH
    from training.eval_depth import evaluate_depth, format_table, save_figure

    if args.figure_frames < 1:
        raise ValueError(f"--figure-frames must be >= 1, got {args.figure_frames}")
    ckpt = load_checkpoint(args.checkpoint)
    seq = open_sequence(args.sequence, **sequence_options(args))
    result = evaluate_depth(
        ckpt, seq,
        max_depth=args.max_depth,
        min_depth=MIN_DEPTH if args.min_depth is None else args.min_depth,
        frames=args.frames,
        device=args.device,
        batch_size=args.batch_size,
        figure_frames=args.figure_frames if args.figure else 0,
        progress=not args.quiet,
    )
    payload = result.to_json()
    payload["checkpoint"] = str(args.checkpoint)
    payload["sequence"] = str(seq.path)
    if args.output:
        from scvo_base.jsonio import write_json

        out = Path(args.output)
        out.parent.mkdir(parents=True, exist_ok=True)
        write_json(out, {**payload, "per_frame": result.per_frame})  # atomic: never a half file
    if args.figure:
        save_figure(result, args.figure, title=f"{Path(args.checkpoint).name} on {seq.name}")
    if args.json:
        print(json.dumps(payload, indent=2))
    else:
        print(f"{args.checkpoint} on {seq.name}: {result.frames} frame(s)")
        print(format_table(result))
    return 0
