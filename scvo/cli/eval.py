"""Evaluate an estimated trajectory against ground truth: ATE and RPE, as evo computes them.

EST and GT are TUM (`timestamp tx ty tz qx qy qz qw`) or KITTI (12 numbers a line) files. Poses are
associated by timestamp within --max-diff seconds (default 0.02 s, the TUM convention; evo's
default is 0.01 s), or by index when the files have no timestamps (KITTI without times files).
Alignment: Umeyama SE(3) (default; RGB-D / stereo), Sim(3) (monocular), or none. RPE is computed
on the aligned estimate over --rpe-delta frames (consecutive pairs, as evo) or seconds (every
start pose, as TUM's evaluate_rpe.py).
"""

from __future__ import annotations

import argparse

NAME = "eval"
HELP = "trajectory metrics (ATE, RPE) of an estimate against ground truth"


# Defaults live in sequences.evaluation (one source); options left unset fall through to them.
# They are restated only in the help text, which a test checks against the library, so that
# building the parser (every `scvo` call) does not import numpy/scipy.
_ALIGN_MODES = ("none", "se3", "sim3")
_RPE_UNITS = ("frames", "seconds")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("est", metavar="EST", help="estimated trajectory (TUM or KITTI file)")
    parser.add_argument("gt", metavar="GT", help="ground-truth trajectory (TUM or KITTI file)")
    parser.add_argument("--align", choices=_ALIGN_MODES,
                        help="Umeyama alignment of EST onto GT (default se3; sim3 for monocular)")
    parser.add_argument("--max-diff", type=float, metavar="S",
                        help="max. timestamp difference when associating poses, seconds "
                             "(default 0.02, the TUM convention; evo's default is 0.01)")
    parser.add_argument("--offset", type=float, metavar="S",
                        help="time offset added to EST's stamps before associating (default 0)")
    parser.add_argument("--rpe-delta", type=float, metavar="N", help="RPE step, in --rpe-unit (default 1)")
    parser.add_argument("--rpe-unit", choices=_RPE_UNITS, help="unit of --rpe-delta (default frames)")
    parser.add_argument("--rpe-all-pairs", action=argparse.BooleanOptionalAction, default=None,
                        help="RPE over every start pose (default: no for frames, as evo; yes for seconds, as TUM)")
    parser.add_argument("--rpe-rel-tol", type=float, metavar="F",
                        help="seconds unit: accepted deviation from the delta, as a fraction of it (default 0.1)")
    parser.add_argument("--est-times", metavar="FILE", help="timestamps of a KITTI EST (one per line)")
    parser.add_argument("--gt-times", metavar="FILE", help="timestamps of a KITTI GT (e.g. times.txt)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument("--plot", metavar="FILE.png", help="write a figure: top view, x/y/z and ATE over time")


def run(args: argparse.Namespace) -> int:
    import json
    import sys

    from pathlib import Path

    from scvo.cli import CliError
    from scvo.cli._common import check_output_file

    # what needs no numpy, first: a missing file or a bad option answers at once
    for path in (args.est, args.gt, args.est_times, args.gt_times):
        if path is not None and not Path(path).is_file():
            raise CliError(f"{path}: file not found" if not Path(path).exists() else f"{path}: not a file")
    if args.plot is not None:
        if not args.plot.lower().endswith(".png"):
            raise CliError(f"--plot expects a .png file name, got {args.plot!r}")
        check_output_file(args.plot, "--plot")

    from sequences.evaluation import evaluate_trajectory, read_trajectory_pair

    est, gt, association, timed = read_trajectory_pair(
        args.est, args.gt, est_times=args.est_times, gt_times=args.gt_times
    )
    if args.rpe_unit == "seconds" and not timed:
        raise CliError(
            f"--rpe-unit seconds needs timestamps, but {args.est} and {args.gt} have none "
            "(KITTI format): give --gt-times or --est-times"
        )
    given = {
        "align": args.align,
        "max_diff": args.max_diff,
        "offset": args.offset,
        "rpe_delta": args.rpe_delta,
        "rpe_unit": args.rpe_unit,
        "rpe_all_pairs": args.rpe_all_pairs,
        "rpe_rel_tol": args.rpe_rel_tol,
    }
    metrics = evaluate_trajectory(
        est,
        gt,
        association=association,
        est_name=str(args.est),
        gt_name=str(args.gt),
        **{k: v for k, v in given.items() if v is not None},
    )
    if args.plot is not None:
        from sequences.plot import plot_trajectory_evaluation

        path = plot_trajectory_evaluation(metrics, args.plot, time_label="time [s]" if timed else "frame")
    if args.json:
        out = metrics.to_dict()
        if args.plot is not None:
            out["plot"] = str(path)
        print(json.dumps(out))
    else:
        print(metrics.format_table())
        if args.plot is not None:
            print(f"plot          {path}")
    sys.stdout.flush()
    return 0
