"""The quick start: make a synthetic dynamic RGB-D sequence on the fly and run the VO on it.

The generator (`scvo synth`) renders a textured room with furniture, a hand-held camera and people
walking through the view, with exact poses, sensor-like depth and mover masks. The VO runs with
--depth sensor (moving-object masks on unless --no-masks), then prints, each with what it means:
  ATE          trajectory error against the generator's camera path (metres; lower is better)
  accuracy     mean distance from the map to the true static room (cm; lower is better)
  completion   mean distance from the whole true room to the map (cm; lower is better). It counts
               walls the camera never saw, so it stays large for short runs; recall is the share of
               the room mapped to within the threshold (higher is better)
  contamination  share of the map that is made of moving people (lower is better; masks lower it)
All figures are in-sample on one synthetic sequence: a smoke test, not a benchmark.

Writes OUT/sequence (the synthetic sequence; reused when it matches the options) and OUT/run (the
outputs of `scvo run`), or OUT/run_no_masks with --no-masks, so the two runs can be compared.
OUT defaults to ./scvo_demo in the current folder.

Examples:
  scvo demo
  scvo demo --out /tmp/scvo_demo --frames 150
  scvo demo --out /tmp/scvo_demo --frames 150 --no-masks       (beside the masked run, to compare)
"""

from __future__ import annotations

import argparse

NAME = "demo"
HELP = "synthetic dynamic sequence made on the fly + VO on it; prints the ATE and map figures, explained"

# The demo's one own default: fewer frames than `scvo synth` (300), so that it answers in about a
# minute on a laptop CPU. Size, movers and seed are SynthConfig's (restated in the help only; a test
# checks them against sequences.synth.SynthConfig).
DEMO_FRAMES = 120
DEFAULT_OUT = "scvo_demo"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", metavar="DIR", default=DEFAULT_OUT,
                        help=f"output folder (default {DEFAULT_OUT}, in the current folder)")
    parser.add_argument("--frames", metavar="N", help=f"frames to generate (default {DEMO_FRAMES})")
    parser.add_argument("--size", metavar="WxH", help="image size (default 320x240, as scvo synth)")
    parser.add_argument("--movers", metavar="K", help="moving people (default 2, as scvo synth)")
    parser.add_argument("--seed", metavar="S", help="generator seed (default 0, as scvo synth)")
    parser.add_argument("--no-masks", action="store_true",
                        help="run the VO without moving-object masks, into OUT/run_no_masks (to compare)")
    parser.add_argument("--rerun", nargs="+", metavar="MODE", default=None, help="rerun logging: save FILE.rrd | spawn | serve | off")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def _synth_config(args):
    """SynthConfig from its defaults, the demo's frame count and the options given."""
    import dataclasses

    from scvo.cli.synth import overrides

    opts = overrides(argparse.Namespace(frames=args.frames if args.frames is not None else str(DEMO_FRAMES),
                                        size=args.size, movers=args.movers, seed=args.seed, fps=None))
    from sequences.synth import SynthConfig  # after the options are checked: a bad one answers at once

    return dataclasses.replace(SynthConfig(), **opts)


def ensure_sequence(folder, cfg, progress: bool):
    """Generate the sequence into ``folder`` unless a complete one with the same config is there."""
    from pathlib import Path

    from scvo_base.config import config_to_dict, load_config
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


def run_folder(out, no_masks: bool):
    """Where a demo run writes: OUT/run (masks on) or OUT/run_no_masks, so neither replaces the other."""
    from pathlib import Path

    return Path(out) / ("run_no_masks" if no_masks else "run")


def explain(metrics: dict, masks: bool) -> list[str]:
    """The figures of a demo run, each with what it measures and which direction is good."""
    lines = []
    if "ate" in metrics:
        ev = metrics["evaluation"]
        lines.append(f"  ATE RMSE {metrics['ate']['rmse'] * 100:.2f} cm: camera path vs the generator's "
                     f"({ev['align']} alignment, {ev['matched']} poses); lower is better")
    mm = metrics.get("map")
    if mm:
        lines.append(f"  accuracy {mm['accuracy_mean_cm']:.2f} cm: map to the true static room; lower is better")
        lines.append(f"  completion {mm['completion_mean_cm']:.2f} cm: the whole true room to the map (walls never "
                     "seen count too, so short runs score high); lower is better")
        if mm.get("recall") is not None:
            lines.append(f"  recall {100 * mm['recall']:.1f} %: share of the room mapped within "
                         f"{mm.get('threshold_cm', 5):g} cm; higher is better")
        if mm.get("mover_fraction") is not None:
            lines.append(f"  mover contamination {100 * mm['mover_fraction']:.2f} %: share of the map made of moving "
                         f"people; lower is better ({'masks on' if masks else 'masks off: compare with OUT/run'})")
    lines.append("  (in-sample figures on one synthetic sequence: a smoke test, not a benchmark)")
    return lines


def run(args: argparse.Namespace) -> int:
    import os

    from scvo.cli._common import OptionError

    scfg = _synth_config(args)  # option errors before anything heavy is imported
    out = args.out
    if os.path.exists(out) and not os.path.isdir(out):
        raise OptionError(f"--out {out}: exists and is not a folder")
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch/open3d load libgomp
    import time
    from pathlib import Path

    from scvo.cli.run import print_summary
    from sequences import open_sequence
    from vo.config import VOConfig
    from vo.pipeline import run_vo
    from vo.rerun_log import parse_rerun_spec

    rerun = parse_rerun_spec(args.rerun)
    out = Path(out)
    t0 = time.perf_counter()
    seq_dir, made = ensure_sequence(out / "sequence", scfg, progress=not args.quiet)
    t_gen = time.perf_counter() - t0
    print(
        f"{'generated' if made else 'reusing'} synthetic sequence {seq_dir}: {scfg.frames} frames "
        f"{scfg.width}x{scfg.height}, {scfg.movers} mover(s), seed {scfg.seed}" + (f" ({t_gen:.1f} s)" if made else "")
    )
    cfg = VOConfig(depth="sensor", size=(scfg.width, scfg.height), use_masks=not args.no_masks)
    seq = open_sequence(seq_dir, size=cfg.size)
    run_dir = run_folder(out, args.no_masks)
    result = run_vo(seq, cfg, run_dir, progress=not args.quiet, rerun=rerun, overwrite=True)  # a re-run replaces its own run
    print_summary(result, run_dir)
    print("what the figures mean:")
    for line in explain(result.metrics, masks=not args.no_masks):
        print(line)
    return 130 if result.interrupted else 0
