"""Run the visual odometry on a sequence: tracking, keyframe pose graph, TSDF map, metrics.

Writes to --out DIR: trajectory.txt (TUM, every frame, optimised; appended live so an interrupted
run leaves a valid prefix), keyframes.txt, graph.json, mesh.ply, cloud.ply, metrics.json (frames,
frames_tracked, fps, per-stage timings_ms, and ATE/RPE as `scvo eval --json` prints them when the
sequence has ground truth), trajectory.png and config.yaml (the resolved configuration).

Depth: --depth sensor uses the sequence's depth (RGB-D; unregistered depth such as 7-Scenes' is
warped into the RGB camera), --depth net runs DepthNet from --checkpoint on keyframes (monocular,
Sim(3) pose graph, Sim(3)-aligned ATE). Without --depth: net when --checkpoint is given, else sensor.
Configuration: defaults < --config FILE.yaml (e.g. a previous run's config.yaml) < options < --set.

Examples:
  scvo run ../shared/data/7scenes_redkitchen_0-499 --out runs/7scenes
  scvo run ../shared/data/kitti07_0-159 --checkpoint runs/kitti.ckpt --size 640x192 --out runs/kitti
  scvo run data/synth --out runs/synth --rerun save runs/synth/run.rrd --set keyframes.max_rotation_deg=5
"""

from __future__ import annotations

import argparse

NAME = "run"
HELP = "visual odometry on a sequence (trajectory, keyframe graph, TSDF map, metrics)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from scvo.cli._common import add_sequence_arguments

    parser.add_argument("sequence", metavar="SEQ", help="sequence folder or video (any format open_sequence reads)")
    parser.add_argument("--out", metavar="DIR", help="output folder (default: scvo_runs/<sequence name>)")
    parser.add_argument("--checkpoint", metavar="CKPT", help="scvo checkpoint (DepthNet + PoseNet) for --depth net / --pose posenet|both")
    parser.add_argument("--depth", choices=("sensor", "net"), help="depth source (default: net with --checkpoint, else sensor)")
    parser.add_argument("--pose", choices=("posenet", "align", "both"),
                        help="initial pose and refinement (default: both with --depth net, else align)")
    parser.add_argument("--aligner", choices=("direct", "open3d"), help="frame aligner (default direct, chosen by measurement)")
    parser.add_argument("--config", metavar="FILE.yaml", help="a VOConfig YAML (e.g. a previous run's config.yaml)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override any config value by its dotted key, e.g. --set keyframes.max_rotation_deg=5 (repeatable)")
    parser.add_argument("--frames", metavar="N", help="process only the first N frames")
    parser.add_argument("--stride", metavar="S", help="use every S-th frame (default 1)")
    parser.add_argument("--no-graph", action="store_true", help="no pose graph: keyframe poses are chained odometry")
    parser.add_argument("--no-loops", action="store_true", help="no loop closures")
    parser.add_argument("--no-masks", action="store_true", help="no moving-object masks (alignment and fusion use every pixel)")
    parser.add_argument("--no-fusion", action="store_true", help="no TSDF map")
    parser.add_argument("--rerun", nargs="+", metavar="MODE", default=None,
                        help="rerun logging: save FILE.rrd | spawn | serve | off (default off)")
    parser.add_argument("--device", help="torch device for the networks: cpu, cuda, auto (default cpu)")
    parser.add_argument("--threads", metavar="N", help="torch CPU threads (default: torch's)")
    parser.add_argument("--guess-intrinsics", action="store_true",
                        help="accept intrinsics guessed from a field of view when the sequence states none")
    parser.add_argument("--adapt-minutes", type=float, metavar="M",
                        help="monocular without --checkpoint: minutes of adaptation to this sequence before the VO "
                             "(default: scvo adapt's; 0 = the shipped model as is); the model goes to OUT/adapt")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_sequence_arguments(parser)


def int_option(text: str | None, option: str, minimum: int = 1) -> int | None:
    """An integer option >= minimum (None when not given); a bad value names the option."""
    from scvo.cli._common import OptionError

    if text is None:
        return None
    try:
        value = int(str(text).strip())
    except ValueError:
        raise OptionError(f"{option}: expected an integer, got {text!r}") from None
    if value < minimum:
        raise OptionError(f"{option}: must be at least {minimum}, got {value}")
    return value


def parse_overrides(items: list[str]) -> dict:
    """["a.b=1", "c=true"] -> {"a.b": 1, "c": True} (values parsed as YAML scalars/lists)."""
    import yaml

    from scvo.cli._common import OptionError

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise OptionError(f"--set: expected KEY=VALUE such as keyframes.max_rotation_deg=5, got {item!r}")
        try:
            out[key.strip()] = yaml.safe_load(value)
        except yaml.YAMLError:
            raise OptionError(f"--set {key}: cannot parse the value {value!r}") from None
    return out


def build_config(args: argparse.Namespace):
    """VOConfig from defaults < --config < options < --set (not yet resolved against the sequence)."""
    import dataclasses

    from depth.config import apply_overrides
    from vo.config import VOConfig, load_vo_config

    cfg = load_vo_config(args.config) if args.config else VOConfig()
    flags: dict = {}
    if args.depth is not None:
        flags["depth"] = args.depth
    if args.pose is not None:
        flags["pose"] = args.pose
    if args.aligner is not None:
        flags["align.method"] = args.aligner
    if args.checkpoint is not None:
        flags["net.checkpoint"] = str(args.checkpoint)
    if args.device is not None:
        flags["net.device"] = args.device
    if args.threads is not None:
        flags["net.threads"] = int_option(args.threads, "--threads")
    if args.size is not None:
        flags["size"] = list(args.size)
    frames = int_option(args.frames, "--frames")
    if frames is not None:
        flags["max_frames"] = frames
    if args.no_graph:
        flags["edges.use_graph"] = False
    if args.no_loops:
        flags["edges.loop_closure"] = False
    if args.no_masks:
        flags["use_masks"] = False
    if args.no_fusion:
        flags["fusion"] = False
    flags.update(parse_overrides(args.overrides))
    cfg = apply_overrides(cfg, flags) if flags else dataclasses.replace(cfg)
    return cfg  # monocular without --checkpoint: run() adapts a model (scvo.workflows)


def open_for_vo(path, cfg, args: argparse.Namespace):
    """The sequence at the processing size, with a clear error when its intrinsics are only guessed."""
    import warnings

    from scvo.cli import CliError
    from scvo.cli._common import sequence_options
    from sequences import GuessWarning, open_sequence

    opts = sequence_options(args)
    opts["size"] = tuple(cfg.size)
    stride = int_option(args.stride, "--stride")
    if stride is not None:
        opts["stride"] = stride
    if cfg.depth == "net" or (cfg.depth == "auto" and cfg.net.checkpoint is not None):
        opts.setdefault("load_depth", False)  # monocular: the sensor's depth (if any) is not used
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GuessWarning)
        seq = open_sequence(path, **opts)
    if seq.sensor.K_source.startswith("guess") and not args.guess_intrinsics:
        raise CliError(
            f"{path}: no intrinsics found (cam.txt, calib.txt, sequence.yaml); the VO needs them: pass "
            "--intrinsics fx,fy,cx,cy (or a file with a 3x3 K), or --guess-intrinsics to accept a "
            f"{seq.sensor.fov_deg:g} deg field-of-view guess"
        )
    return seq


def print_summary(result, out_dir) -> None:
    m = result.metrics
    line = (
        f"{m['frames']} frames ({m['frames_tracked']} tracked, {m['frames_lost']} lost), "
        f"{m['keyframes']} keyframes, {m['edges'].get('loop', 0)} loop closures, "
        f"{m['fps']:.1f} fps ({m['fps_tracking']:.1f} fps tracking)"
    )
    print(line)
    if "ate" in m:
        ev = m["evaluation"]
        print(
            f"ATE RMSE {m['ate']['rmse']:.4f} m ({ev['align']} alignment, {ev['matched']} poses matched within "
            f"{ev['max_diff']:g} s); RPE/{ev['rpe_delta']} {ev['rpe_unit']} {m['rpe']['trans_rmse']:.4f} m, "
            f"{m['rpe']['rot_rmse_deg']:.3f} deg"
        )
    if "map" in m:
        mm = m["map"]
        print(
            f"map: accuracy {mm['accuracy_mean_cm']:.2f} cm, completion {mm['completion_mean_cm']:.2f} cm, "
            f"mover contamination {100 * (mm['mover_fraction'] or 0):.2f} % of the map"
        )
    if result.interrupted:
        print("interrupted: outputs hold what was processed")
    print(f"outputs in {out_dir}")


def run(args: argparse.Namespace) -> int:
    import os

    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch/open3d load libgomp
    from pathlib import Path

    from vo.pipeline import build_predictor, run_vo
    from vo.rerun_log import parse_rerun_spec

    rerun = parse_rerun_spec(args.rerun)  # option errors before any work
    cfg = build_config(args)
    seq = open_for_vo(args.sequence, cfg, args)
    out = Path(args.out) if args.out else Path("scvo_runs") / seq.name
    from scvo.cli._common import sequence_options
    from scvo.workflows import prepare_monocular

    # monocular: no --checkpoint -> adapt the shipped model to this sequence; the model's training size unless --size
    cfg, _, changed = prepare_monocular(args.sequence, out, cfg, seq.has_depth, minutes=args.adapt_minutes,
                                        sequence_options=sequence_options(args), size_given=args.size is not None,
                                        progress=not args.quiet)
    if changed:
        seq = open_for_vo(args.sequence, cfg, args)
    cfg = cfg.resolve(seq.has_depth, str(args.sequence))
    predictor = build_predictor(cfg)  # a bad checkpoint fails here, before any output is written
    result = run_vo(seq, cfg, out, predictor=predictor, progress=not args.quiet, rerun=rerun)
    print_summary(result, out)
    return 130 if result.interrupted else 0
