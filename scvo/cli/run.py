"""Run the visual odometry on a sequence: tracking, keyframe pose graph, TSDF map, metrics.

Writes to --out DIR: trajectory.txt (TUM, every frame, optimised; appended live so an interrupted
run leaves a valid prefix), keyframes.txt, graph.json, mesh.ply, cloud.ply, metrics.json (frames,
frames_tracked, fps, per-stage timings_ms, and ATE/RPE as `scvo eval --json` prints them when the
sequence has ground truth), trajectory.png and config.yaml (the resolved configuration).

Depth: --depth sensor uses the sequence's depth (RGB-D; unregistered depth such as 7-Scenes' is
warped into the RGB camera), --depth net runs DepthNet from --checkpoint on keyframes (monocular,
Sim(3) pose graph, Sim(3)-aligned ATE). Without --depth: net when --checkpoint is given, else sensor.
Configuration: defaults < --config FILE.yaml (e.g. a previous run's config.yaml) < options < --set;
settings that depend on the mode (monocular: Sim(3) graph, the checkpoint's depth range, ...) apply
to every key not set so; config.yaml holds exactly the configuration that ran. An output folder
that holds a run's outputs is refused unless --overwrite (which removes them first).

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
    parser.add_argument("--pose", choices=("posenet", "align", "both", "flow"),
                        help="initial pose and refinement (default: flow with --depth net, else align); flow: optical "
                             "flow + essential matrix / PnP, scale from DepthNet (vo.mono)")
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
    parser.add_argument("--device", help="torch device for the networks: cpu, cuda, auto (default auto)")
    parser.add_argument("--threads", metavar="N", help="torch CPU threads (default: torch's)")
    parser.add_argument("--backend", choices=("torch", "onnxruntime", "openvino"),
                        help="inference backend for the networks (default torch; openvino: pip install 'scvo[openvino]')")
    parser.add_argument("--precision", choices=("float32", "bfloat16", "float16", "int8"),
                        help="network precision (default float32; int8 with --backend openvino, calibrated on "
                             "net.calibration_frames frames of the sequence)")
    parser.add_argument("--guess-intrinsics", action="store_true",
                        help="accept intrinsics guessed from a field of view when the sequence states none")
    parser.add_argument("--adapt-minutes", type=float, metavar="M",
                        help="monocular without --checkpoint: minutes of adaptation to this sequence before the VO "
                             "(default: scvo adapt's; 0 = the shipped model as is); the model goes to OUT/adapt")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the outputs of an earlier run in --out (they are removed first)")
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
    """``scvo.cli._common.parse_set_items``, the one --set parser (this name is kept for scvo adapt)."""
    from scvo.cli._common import parse_set_items

    return parse_set_items(items)


def build_config(args: argparse.Namespace):
    """(VOConfig from defaults < --config < options < --set, the dotted keys the user set), not yet
    resolved against the sequence (``vo.config.resolve`` never overrides those keys)."""
    import dataclasses

    from scvo.cli._common import check_device, parse_set_items
    from scvo_base.config import apply_overrides
    from vo.config import VOConfig, config_file_keys, load_vo_config

    cfg = load_vo_config(args.config) if args.config else VOConfig()
    user_set = config_file_keys(args.config) if args.config else set()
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
        flags["net.device"] = check_device(args.device)
    if args.threads is not None:
        flags["net.threads"] = int_option(args.threads, "--threads")
    if args.backend is not None:
        flags["net.backend"] = args.backend
    if args.precision is not None:
        flags["net.precision"] = args.precision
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
    if args.guess_intrinsics:
        flags["accept_guessed_intrinsics"] = True
    flags.update(parse_set_items(args.overrides))  # non-finite values: refused by VOConfig
    cfg = apply_overrides(cfg, flags) if flags else dataclasses.replace(cfg)
    return cfg, user_set | set(flags)


def open_for_vo(path, cfg, args: argparse.Namespace):
    """The sequence as the VO opens it (``vo.run_loop.open_for_vo``: processing size, no depth in
    monocular mode, guessed intrinsics refused) with the sequence options given."""
    from scvo.cli._common import sequence_options
    from vo.run_loop import open_for_vo as open_sequence_for_vo

    opts = sequence_options(args)
    opts.pop("size", None)  # cfg.size (--size went into it)
    stride = int_option(args.stride, "--stride")
    if stride is not None:
        opts["stride"] = stride
    return open_sequence_for_vo(path, cfg, **opts)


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
    p = (m.get("mono") or {}).get("depth_exponent_final")
    if p is not None and p != 1.0:
        print(f"network depth linearised with exponent {p:.2f} (the DepthNet compresses depth; mono.calibration)")
    ba = (m.get("mono") or {}).get("bundle_adjustment")
    if ba is not None:
        if ba["applied"]:
            print(f"bundle adjustment: {ba['landmarks']} landmarks, {ba['observations']} observations "
                  f"({ba['outliers']} outliers dropped), reprojection RMS {ba['rms_px_after']:.2f} px, {ba['seconds']:.1f} s")
        else:
            print(f"bundle adjustment not applied ({ba['reason']}): keyframe poses from the pose graph")
    if "map" in m:
        mm = m["map"]
        print(
            f"map: accuracy {mm['accuracy_mean_cm']:.2f} cm, completion {mm['completion_mean_cm']:.2f} cm, "
            f"mover contamination {100 * (mm['mover_fraction'] or 0):.2f} % of the map"
        )
    from vo.report import stage_breakdown

    if m.get("timings_ms"):
        print(stage_breakdown(m["timings_ms"]))
    if result.interrupted:
        by = f" by {result.signal}" if result.signal else ""
        print(f"interrupted{by}: outputs hold what was processed")
    print(f"outputs in {out_dir}")


def run(args: argparse.Namespace) -> int:
    import os

    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch/open3d load libgomp
    from pathlib import Path

    from scvo.cli._common import check_output_file, require_checkpoint_path, require_sequence_path

    require_sequence_path(args.sequence)  # answered before torch/open3d are imported
    from vo.rerun_log import parse_rerun_spec

    rerun = parse_rerun_spec(args.rerun)  # option errors before any work
    if rerun[0] == "save":
        check_output_file(rerun[1], "--rerun save")
    from vo import outputs
    from vo.run_loop import run_vo

    cfg, user_set = build_config(args)
    seq = open_for_vo(args.sequence, cfg, args)  # missing or guessed intrinsics: refused here
    if args.checkpoint is not None:
        require_checkpoint_path(args.checkpoint)  # before torch is imported
    out = Path(args.out) if args.out else Path("scvo_runs") / seq.name
    outputs.check_out_dir(out, args.overwrite)  # an earlier run's outputs: refused before any work
    from scvo.cli._common import sequence_options
    from scvo.workflows import prepare_monocular

    # monocular: no --checkpoint -> adapt the shipped model to this sequence; the model's training size unless --size
    cfg, _, changed = prepare_monocular(args.sequence, out, cfg, seq.has_depth, minutes=args.adapt_minutes,
                                        sequence_options=sequence_options(args), size_given=args.size is not None,
                                        progress=not args.quiet, overwrite=args.overwrite)
    if changed:
        user_set = set(user_set) | {"net.checkpoint", "size"}
        seq = open_for_vo(args.sequence, cfg, args)
    result = run_vo(seq, cfg, out, progress=not args.quiet, rerun=rerun, user_set=user_set, overwrite=args.overwrite)
    print_summary(result, out)
    return exit_code(result)


def exit_code(result) -> int:
    """0; after an interrupt 128 + the signal (130 Ctrl-C, 143 SIGTERM), as the shell reports it."""
    from vo.interrupt import EXIT_CODES

    if not result.interrupted:
        return 0
    return EXIT_CODES.get(result.signal or "SIGINT", 130)
