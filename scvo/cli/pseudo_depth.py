"""Run a pseudo-depth teacher once per frame and cache its output for training (resumable).

Teachers (no downloads; models are local files):
  synthetic          the generator's simulated teacher output, SEQ/pseudo_depth/<frame>.npy
  folder:PATH        precomputed maps PATH/<frame_id>.{npy,pfm,tif,tiff,png}, any resolution; {seq} in
                     PATH stands for the sequence folder (folder:{seq}/leres)
  torchscript:FILE   a TorchScript .pt (torch.jit.save) or torch.export .pt2 model
  onnx:FILE          an ONNX model (needs onnxruntime)
A model gets (1, 3, h, w) float32 RGB, (rgb/255 - mean) / std, at --input-size (default: the image
size, or the ONNX model's fixed size), and must return one (h', w') map. --kind disparity for models
whose output grows with nearness (DPT, MiDaS, Depth Anything relative).

Output: DIR/<seq>-<hash>/<name>/<frame_id>.npy (float16, depth-like, median 1) and a manifest.json,
DIR = --cache-dir, default the user cache folder ($SCVO_CACHE_DIR/pseudo_depth, else
$XDG_CACHE_HOME/scvo/pseudo_depth, else ~/.cache/scvo/pseudo_depth): nothing is written into the
input folder (a cache earlier versions made in SEQ/pseudo_depth_cache/ is still used). Frames already
cached are skipped, so an interrupted run continues where it stopped; a run that fails before its
first map writes nothing.

Example:
  scvo pseudo-depth data/fr3_walking_xyz --teacher onnx:dpt_hybrid_384.onnx --kind disparity --input-size 384x384
"""

from __future__ import annotations

import argparse

from scvo.cli._common import add_sequence_arguments, parse_size, sequence_options

NAME = "pseudo-depth"
HELP = "cache a teacher's pseudo-depth for every frame of a sequence (for SC-DepthV3 training)"


def _triple(text: str, option: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.replace(",", " ").split())
    except ValueError:
        values = ()
    if len(values) != 3:
        raise ValueError(f"{option}: expected three numbers 'r,g,b', got {text!r}")
    return values


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("sequences", nargs="+", metavar="SEQ", help="sequence folder(s) or video(s)")
    parser.add_argument("--teacher", required=True, metavar="SPEC",
                        help="synthetic | folder:PATH | torchscript:FILE | onnx:FILE")
    parser.add_argument("--kind", choices=("depth", "disparity"), default=None,
                        help="what the teacher outputs: depth (larger = farther, default) or disparity")
    parser.add_argument("--name", default=None, help="cache folder name (default from the teacher, e.g. onnx-dpt)")
    parser.add_argument("--cache-dir", default=None, metavar="DIR",
                        help="write under DIR/<seq>-<hash>/<name>/ (default: the user cache folder, "
                             "$SCVO_CACHE_DIR/pseudo_depth or ~/.cache/scvo/pseudo_depth)")
    parser.add_argument("--input-size", default=None, metavar="WxH", help="model input size (model teachers)")
    parser.add_argument("--mean", default=None, metavar="R,G,B", help="model input mean (default ImageNet)")
    parser.add_argument("--std", default=None, metavar="R,G,B", help="model input std (default ImageNet)")
    parser.add_argument("--device", default=None, help="torch device for torchscript teachers (default cpu)")
    parser.add_argument("--storage-size", default=None, metavar="WxH",
                        help="store maps at WxH (default: the image size as the sequence opens)")
    parser.add_argument("--overwrite", action="store_true", help="recompute every frame, replacing the cache")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_sequence_arguments(parser)


def config_from_args(args: argparse.Namespace):
    """The PseudoDepthConfig the options describe (its defaults for anything not given)."""
    from training.pseudo_depth import PseudoDepthConfig, parse_teacher_spec

    parse_teacher_spec(args.teacher)  # a bad spec fails before any sequence is opened
    overrides = {"teacher": args.teacher}
    if args.kind is not None:
        overrides["kind"] = args.kind
    if args.name:
        overrides["name"] = args.name
    if args.cache_dir:
        overrides["cache_dir"] = args.cache_dir
    if args.input_size:
        overrides["input_size"] = parse_size(args.input_size, "--input-size")
    if args.mean:
        overrides["mean"] = _triple(args.mean, "--mean")
    if args.std:
        overrides["std"] = _triple(args.std, "--std")
    if args.device:
        overrides["device"] = args.device
    if args.storage_size:
        overrides["storage_size"] = parse_size(args.storage_size, "--storage-size")
    return PseudoDepthConfig(**overrides)


def run(args: argparse.Namespace) -> int:
    from scvo.cli._common import check_device, check_output_folder, require_sequence_path

    for path in args.sequences:  # before the (slow) imports
        require_sequence_path(path)
    check_device(args.device)
    if args.cache_dir:
        check_output_folder(args.cache_dir, "--cache-dir")
    from sequences import open_sequence
    from training.pseudo_depth import cache_for, compute_pseudo_depth, make_teacher

    cfg = config_from_args(args)
    options = sequence_options(args)
    options.setdefault("load_depth", False)  # a teacher sees RGB only; depth decoding would be wasted time
    seqs = [open_sequence(p, **options) for p in args.sequences]  # every path checked before the long part
    teacher = make_teacher(cfg)
    for seq in seqs:
        cache = cache_for(seq.path, seq.name, cfg)
        result = compute_pseudo_depth(seq, teacher, cache, storage_size=cfg.storage_size,
                                      overwrite=args.overwrite, progress=not args.quiet)
        print(f"{seq.name}: teacher {teacher.name}: {result.computed} frames computed, "
              f"{result.skipped} already cached -> {result.directory}")
    return 0
