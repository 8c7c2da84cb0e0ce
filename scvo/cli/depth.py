"""Predict depth for every frame of a sequence and write it to a folder.

Writes OUT/depth/<frame_id>.png (16-bit, depth x png_scale, 0 = invalid), OUT/preview/<frame_id>.jpg
(colourised inverse depth) and OUT/depth_info.yaml (png_scale, size, K of the maps, model config,
source sequence, checkpoint). Depth is in the network's units: scale-consistent along a sequence,
not metric. Interrupted runs resume: frames already written are skipped; a folder written by
another checkpoint (or png scale, or size) is refused unless --overwrite.

Examples:
  scvo depth runs/tum/last.ckpt data/rgbd_dataset_freiburg1_xyz out/fr1_depth --batch-size 4
  scvo depth runs/tum/last.ckpt clip.mp4 out/clip_depth --frames ::5 --out-size model
"""

from __future__ import annotations

import argparse

NAME = "depth"
HELP = "write depth maps (16-bit PNG + previews) for a whole sequence"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from scvo.cli._common import add_sequence_arguments

    parser.add_argument("checkpoint", metavar="CKPT", help="checkpoint written by 'scvo train'")
    parser.add_argument("sequence", metavar="SEQ", help="sequence folder or video (any format open_sequence reads)")
    parser.add_argument("out", metavar="OUT", help="output folder")
    add_sequence_arguments(parser)
    parser.add_argument("--frames", metavar="START:END[:STRIDE]",
                        help="a slice of the sequence's frames, e.g. 0:100 or ::5 (default: all)")
    parser.add_argument("--out-size", metavar="WxH",
                        help="size of the written maps: WxH, or 'model' for the network's (default: the frames' size)")
    parser.add_argument("--png-scale", type=float, metavar="S",
                        help="PNG value = depth x S (default: 500 for max_depth 100, the largest round "
                             "value that does not saturate 16 bits)")
    parser.add_argument("--batch-size", type=int, default=4, metavar="N", help="frames per network call (default 4)")
    parser.add_argument("--device", default="auto", help="cpu, cuda, cuda:N or auto (default auto)")
    parser.add_argument("--threads", type=int, metavar="N", help="torch CPU threads (default: torch's)")
    parser.add_argument("--precision", choices=("float32", "bfloat16", "float16", "int8"), default="float32",
                        help="inference precision (default float32; bfloat16 is faster on recent CPUs; int8 needs "
                             "--backend openvino and calibrates on frames spread over the selection, as many as scvo run's "
                             "net.calibration_frames)")
    parser.add_argument("--backend", choices=("torch", "onnxruntime", "openvino"), default="torch",
                        help="inference backend (default torch; openvino: pip install 'scvo[openvino]')")
    parser.add_argument("--overwrite", action="store_true", help="recompute frames already in OUT")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _frame_slice(text: str | None) -> dict:
    """'START:END[:STRIDE]' -> open_sequence's start/end/stride (only those given)."""
    from scvo.cli import CliError

    if not text:
        return {}
    parts = text.split(":")
    if len(parts) not in (2, 3):
        raise CliError(f"--frames: expected START:END[:STRIDE] such as 0:100 or ::5, got {text!r}")
    try:
        values = [int(p) if p.strip() else None for p in parts]
    except ValueError:
        raise CliError(f"--frames: expected integers in START:END[:STRIDE], got {text!r}") from None
    if any(v is not None and v < 0 for v in values) or (len(values) == 3 and values[2] == 0):
        raise CliError(f"--frames: START, END >= 0 and STRIDE >= 1 expected, got {text!r}")
    out = {}
    for key, v in zip(("start", "end", "stride"), values):
        if v is not None:
            out[key] = v
    return out


def run(args: argparse.Namespace) -> int:
    import os
    import sys
    from pathlib import Path

    # torch's OpenMP threads spin while they wait by default; on cores shared with other work that
    # made inference 3-8x slower (benches/bench_depth.py --omp-wait-policy). It must be set before
    # torch loads; a value the user set wins.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

    from scvo.cli._common import check_device, require_checkpoint_path, require_sequence_path

    # what can be checked without torch, first (an error answers at once)
    require_checkpoint_path(args.checkpoint)
    require_sequence_path(args.sequence)
    check_device(args.device)
    frame_slice = _frame_slice(args.frames)
    if args.batch_size < 1:
        raise ValueError(f"--batch-size must be >= 1, got {args.batch_size}")
    if Path(args.out).exists() and not Path(args.out).is_dir():
        raise ValueError(f"{args.out}: exists and is not a folder")

    from depth.folder_writer import file_sha256, write_depth_folder
    from depth.predictor import DepthPredictor
    from scvo import __version__
    from scvo.cli._common import parse_size, sequence_options
    from sequences import open_sequence

    out_size = None
    if args.out_size:
        out_size = "model" if args.out_size == "model" else parse_size(args.out_size, "--out-size")
    # every RGB frame gets a depth map, with or without a sensor depth to associate with
    options = {"load_depth": False, **sequence_options(args), **frame_slice}
    seq = open_sequence(args.sequence, **options)
    from vo.config import NetModeConfig  # one source of the calibration count with scvo run

    calibration = seq.spread_images(NetModeConfig().calibration_frames) if args.precision == "int8" else None
    predictor = DepthPredictor(args.checkpoint, device=args.device, threads=args.threads, precision=args.precision,
                               backend=args.backend, calibration=calibration)
    frame_ids = [seq.frame_id(i) for i in range(len(seq))]

    def load_frame(i):
        frame = seq[i]
        return frame.image, frame.K

    summary = write_depth_folder(
        predictor, frame_ids, load_frame, args.out,
        out_size=out_size, png_scale=args.png_scale, batch_size=args.batch_size,
        overwrite=args.overwrite, progress=not args.no_progress,
        info={
            "sequence": seq.describe(),
            "checkpoint": str(args.checkpoint),
            "checkpoint_sha256": file_sha256(args.checkpoint),  # a resume with another model is refused
            "device": str(predictor.device),
            "precision": predictor.precision,
            "backend": predictor.backend,
            "scvo_version": __version__,
        },
    )
    print(
        f"wrote {summary.written} depth maps to {args.out} ({summary.skipped_existing} already there); "
        f"scale in {summary.info_path}",
        file=sys.stderr,
    )
    return 0
