"""Adapt DepthNet + PoseNet to one sequence or video: self-supervised training on its own frames
for a time budget, warm-started from the compact model that ships with scvo (or --checkpoint).

SC-Depth V1 losses (photometric weighted by the self-discovered mask, auto-masking, minimum
reprojection, geometry consistency, smoothness); SC-DepthV3 when a teacher is given
(--pseudo-depth SPEC). Ground truth is never read. The progress bar shows the loss terms and the
time left. OUT gets model.ckpt (weights only, float16: what `scvo run --checkpoint` reads),
last.ckpt (with the optimiser, for resuming), config.yaml, adapt.yaml and metrics.csv. Running the
same command again resumes an interrupted adaptation (the training time already spent counts) or
reuses a finished one; a larger --adapt-minutes trains on. `scvo run SEQ` in monocular mode without
--checkpoint does this by itself (into OUT/adapt).
Intrinsics: as `scvo run`, the sequence must state them (cam.txt, calib.txt, sequence.yaml,
--intrinsics) or --guess-intrinsics accepts a field-of-view guess.

Examples:
  scvo adapt ../shared/data/davis_lady_running/lady-running.mp4 --guess-intrinsics --out runs/lady-model
  scvo run ../shared/data/davis_lady_running/lady-running.mp4 --guess-intrinsics --checkpoint runs/lady-model/model.ckpt --out runs/lady
"""

from __future__ import annotations

import argparse

NAME = "adapt"
HELP = "adapt a model to one sequence/video by self-supervised training on it, for a time budget"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from scvo.cli._common import add_sequence_arguments
    from training.adapt import DEFAULT_MINUTES

    parser.add_argument("sequence", metavar="SEQ", help="sequence folder or video (any format open_sequence reads)")
    parser.add_argument("--out", required=True, metavar="DIR", help="adaptation folder (model.ckpt, last.ckpt, ...)")
    parser.add_argument("--adapt-minutes", type=float, default=None, metavar="M",
                        help=f"training-time budget in minutes (default {DEFAULT_MINUTES:g}: a 65-500 frame video "
                             "finishes in <= 10 minutes on 2 CPU cores; a GPU does many more iterations in it)")
    parser.add_argument("--checkpoint", metavar="WARM_START",
                        help="checkpoint to start from (default: the shipped model; 'none' = random init)")
    parser.add_argument("--pseudo-depth", metavar="SPEC",
                        help="teacher for SC-DepthV3 (synthetic | folder:PATH | torchscript:FILE | onnx:FILE); default V1")
    parser.add_argument("--batch-size", type=int, metavar="B", help="snippets per step (default 4)")
    parser.add_argument("--lr", type=float, metavar="LR", help="Adam learning rate (default 1e-4)")
    parser.add_argument("--frame-skip", type=int, metavar="K",
                        help="references are t-K and t+K (default 1; 0: K from the video's motion, so that "
                             "the references move ~3 px at the training size)")
    parser.add_argument("--threads", type=int, metavar="N", help="torch threads (default: torch's)")
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"), help="default auto (CUDA when available)")
    parser.add_argument("--guess-intrinsics", action="store_true",
                        help="accept intrinsics guessed from a field of view when the sequence states none")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="any training config key (dotted, as scvo train --set), e.g. data.static_filter.measure=none")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_sequence_arguments(parser)


def adapt_config(args: argparse.Namespace):
    """AdaptConfig from the command line (the dataclass defaults for what is not given)."""
    from scvo.cli._common import sequence_options
    from training.adapt import AdaptConfig

    kw: dict = {}
    if args.adapt_minutes is not None:
        kw["minutes"] = args.adapt_minutes
    if args.checkpoint is not None:
        kw["warm_start"] = args.checkpoint
    if args.pseudo_depth:
        kw["teacher"] = args.pseudo_depth
    if args.size is not None:
        kw["size"] = tuple(args.size)
    for attr in ("batch_size", "lr", "frame_skip", "threads", "device"):
        if getattr(args, attr) is not None:
            kw[attr] = getattr(args, attr)
    opts = {k: v for k, v in sequence_options(args).items() if k != "size"}
    if "K" in opts:
        opts["K"] = opts["K"].tolist()
    kw["sequence_options"] = opts
    kw["accept_guessed_intrinsics"] = bool(args.guess_intrinsics)
    if args.set:
        from scvo.cli.run import parse_overrides

        kw["train_set"] = parse_overrides(args.set)
    return AdaptConfig(**kw)


def check_intrinsics(path, options: dict, guess_ok: bool) -> None:
    """The rule of `scvo run`: guessed intrinsics only with --guess-intrinsics."""
    import warnings

    from scvo.cli import CliError
    from sequences import GuessWarning, open_sequence

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GuessWarning)
        seq = open_sequence(path, **{**options, "load_depth": False})
    from sequences.intrinsics import require_stated_intrinsics

    try:
        require_stated_intrinsics(seq, guess_ok, "adaptation")
    except ValueError as exc:
        raise CliError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    import os

    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads libgomp (see scvo depth)
    from training.adapt import adapt

    cfg = adapt_config(args)
    check_intrinsics(args.sequence, cfg.sequence_options, args.guess_intrinsics)
    result = adapt(args.sequence, args.out, cfg, progress=not args.quiet)
    how = ("reused (its budget was already spent; a larger --adapt-minutes trains on)" if result.reused
           else f"{'resumed, ' if result.resumed else ''}{result.wall_s:.0f} s with set-up")
    warm = result.warm_start or "random init"
    print(f"adapted ({result.mode}, from {warm}, frame skip {result.frame_skip}): {result.iterations} iterations, "
          f"{result.train_s:.0f} s of training, "
          f"{how} -> {result.model_path}")
    return 0
