"""Write a synthetic dynamic RGB-D sequence in the TUM layout: a textured room with furniture, a
hand-held camera and people-sized objects walking through the view. Per frame: RGB, metric depth,
the camera pose, a mask of the moving objects and a simulated pseudo-depth; plus the static scene's
mesh and the movers' swept surface for evaluating maps. Deterministic for a given seed.

Examples:
  scvo synth out/synth --frames 300 --size 320x240 --movers 2 --seed 0
  scvo synth out/synth_b --config out/synth/synth_config.yaml --seed 1
"""

from __future__ import annotations

import argparse

NAME = "synth"
HELP = "write a synthetic dynamic RGB-D sequence (TUM layout, GT depth/poses/masks, pseudo-depth)"

# Defaults live in sequences.synth.SynthConfig (one source); they are restated only in the help
# text so that building the parser does not import the generator. Options left unset fall through.


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out", metavar="OUT", help="output folder (created; must be empty unless --overwrite)")
    parser.add_argument("--frames", metavar="N", help="number of frames (default 300, at least 3)")
    parser.add_argument("--size", metavar="WxH", help="image size (default 320x240)")
    parser.add_argument("--movers", metavar="K", help="number of independently moving people-sized objects (default 2)")
    parser.add_argument("--seed", metavar="S", help="random seed (default 0); the same seed gives identical files")
    parser.add_argument("--fps", metavar="F", help="frame rate, sets the timestamps (default 30)")
    parser.add_argument("--exact-depth", action="store_true",
                        help="write the exact ray-cast depth (default: a structured-light sensor's noise, "
                             "quantisation and holes; SynthConfig.depth_model)")
    parser.add_argument("--exact-teacher", action="store_true",
                        help="pseudo-depth with exact object boundaries from the surface ids (default: a "
                             "monocular network's errors; SynthConfig.pseudo_model)")
    parser.add_argument("--config", metavar="FILE.yaml",
                        help="a SynthConfig YAML (e.g. a previous synth_config.yaml); the options above override it")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the previous synthetic sequence in OUT (only one written by scvo synth)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _int(text: str, option: str, minimum: int) -> int:
    from scvo.cli._common import OptionError

    try:
        value = int(str(text).strip())
    except ValueError:
        raise OptionError(f"{option}: expected an integer, got {text!r}") from None
    if value < minimum:
        raise OptionError(f"{option}: must be at least {minimum}, got {value}")
    return value


def _float(text: str, option: str) -> float:
    from scvo.cli._common import OptionError

    try:
        value = float(text)
    except ValueError:
        raise OptionError(f"{option}: expected a number, got {text!r}") from None
    if not 0 < value < float("inf"):
        raise OptionError(f"{option}: must be a positive number, got {text!r}")
    return value


def overrides(args: argparse.Namespace) -> dict:
    """SynthConfig fields set on the command line; a bad value is a ValueError naming its option."""
    from scvo.cli._common import parse_size

    out = {}
    if args.frames is not None:
        out["frames"] = _int(args.frames, "--frames", 3)
    if args.size is not None:
        out["width"], out["height"] = parse_size(args.size, "--size")
        if min(out["width"], out["height"]) < 16:
            from scvo.cli._common import OptionError

            raise OptionError(f"--size: width and height must be at least 16 pixels, got {args.size!r}")
    if args.movers is not None:
        out["movers"] = _int(args.movers, "--movers", 0)
    if args.seed is not None:
        out["seed"] = _int(args.seed, "--seed", 0)
    if args.fps is not None:
        out["fps"] = _float(args.fps, "--fps")
    if getattr(args, "exact_depth", False):
        out["depth_model"] = "exact"
    if getattr(args, "exact_teacher", False):
        out["pseudo_model"] = "exact"
    return out


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import time

    opts = overrides(args)  # option errors come before any work (and any heavy import)

    from scvo_base.config import load_config
    from sequences.synth import SynthConfig, generate_sequence
    cfg = load_config(SynthConfig, args.config) if args.config else SynthConfig()
    cfg = dataclasses.replace(cfg, **opts)
    start = time.perf_counter()
    out = generate_sequence(args.out, cfg, overwrite=args.overwrite, progress=not args.quiet)
    print(
        f"wrote {cfg.frames} frames {cfg.width}x{cfg.height} with {cfg.movers} mover(s), seed {cfg.seed}, "
        f"to {out} in {time.perf_counter() - start:.1f} s"
    )
    return 0
