"""The quick start: make a synthetic dynamic RGB-D sequence on the fly and run the VO on it.

The generator (`scvo synth`) renders a textured room with furniture, a hand-held camera and people
walking through the view, with exact depth, poses and mover masks. The VO runs with --depth sensor
(moving-object masks on), then the ATE against the generator's trajectory and the map's accuracy,
completion and mover contamination against its static scene are printed.

Writes DIR/sequence (the synthetic sequence; reused when it matches the options) and DIR/run (the
outputs of `scvo run`). Example: scvo demo --out /tmp/scvo_demo --frames 150
"""

from __future__ import annotations

import argparse

NAME = "demo"
HELP = "synthetic dynamic sequence made on the fly + VO on it; prints the ATE and map figures"

DEFAULT_FRAMES = 120
DEFAULT_SIZE = "320x240"
DEFAULT_MOVERS = 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", metavar="DIR", default="scvo_demo", help="output folder (default scvo_demo)")
    parser.add_argument("--frames", metavar="N", default=str(DEFAULT_FRAMES), help=f"frames to generate (default {DEFAULT_FRAMES})")
    parser.add_argument("--size", metavar="WxH", default=DEFAULT_SIZE, help=f"image size (default {DEFAULT_SIZE})")
    parser.add_argument("--movers", metavar="K", default=str(DEFAULT_MOVERS), help=f"moving people (default {DEFAULT_MOVERS})")
    parser.add_argument("--seed", metavar="S", default="0", help="generator seed (default 0)")
    parser.add_argument("--no-masks", action="store_true", help="run the VO without moving-object masks (to compare)")
    parser.add_argument("--rerun", nargs="+", metavar="MODE", default=None, help="rerun logging: save FILE.rrd | spawn | serve | off")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def _synth_config(args):
    from scvo.cli._common import parse_size
    from scvo.cli.run import int_option
    from sequences.synth import SynthConfig

    w, h = parse_size(args.size)
    return SynthConfig(
        frames=int_option(args.frames, "--frames", 3),
        width=w,
        height=h,
        movers=int_option(args.movers, "--movers", 0),
        seed=int_option(args.seed, "--seed", 0),
    )


def ensure_sequence(folder, cfg, progress: bool):
    """Generate the sequence into ``folder`` unless a complete one with the same config is there."""
    from pathlib import Path

    from depth.config import config_to_dict, load_config
    from sequences.synth import SynthConfig, generate_sequence

    folder = Path(folder)
    if (folder / "sequence.yaml").is_file() and (folder / "synth_config.yaml").is_file():
        try:
            if config_to_dict(load_config(SynthConfig, folder / "synth_config.yaml")) == config_to_dict(cfg):
                return folder, False
        except ValueError:
            pass
    generate_sequence(folder, cfg, overwrite=True, progress=progress)
    return folder, True


def run(args: argparse.Namespace) -> int:
    import os

    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch/open3d load libgomp
    import time
    from pathlib import Path

    from scvo.cli.run import print_summary
    from sequences import open_sequence
    from vo.config import VOConfig
    from vo.pipeline import run_vo
    from vo.rerun_log import parse_rerun_spec

    rerun = parse_rerun_spec(args.rerun)
    scfg = _synth_config(args)
    out = Path(args.out)
    t0 = time.perf_counter()
    seq_dir, made = ensure_sequence(out / "sequence", scfg, progress=not args.quiet)
    t_gen = time.perf_counter() - t0
    print(
        f"{'generated' if made else 'reusing'} synthetic sequence {seq_dir}: {scfg.frames} frames "
        f"{scfg.width}x{scfg.height}, {scfg.movers} mover(s), seed {scfg.seed}" + (f" ({t_gen:.1f} s)" if made else "")
    )
    cfg = VOConfig(depth="sensor", size=(scfg.width, scfg.height), use_masks=not args.no_masks)
    seq = open_sequence(seq_dir, size=cfg.size)
    result = run_vo(seq, cfg, out / "run", progress=not args.quiet, rerun=rerun)
    print_summary(result, out / "run")
    return 130 if result.interrupted else 0
