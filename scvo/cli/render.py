"""Render a run's TSDF map (RUN_DIR/mesh.ply) to a PNG, headless: Open3D's CPU ray casting, no
display and no GPU needed.

    scvo render runs/lady                               # writes runs/lady/mesh.png
    scvo render runs/lady --out lady.png --size 800x600

Two panels side by side, each --size: (a) the view of the middle keyframe's camera, pulled back
along its optical axis (the scene as the video showed it); (b) an oblique view from above that
frames the whole map, with the keyframe path drawn on it (green start, red end). Surfaces carry
the map's colours, shaded by their angle to the view. Reads RUN_DIR/mesh.ply, RUN_DIR/keyframes.txt
(trajectory.txt without it) and the run's intrinsics (metrics.json; else config.yaml's size with a
60 deg horizontal field of view).
"""

from __future__ import annotations

import argparse

NAME = "render"
HELP = "render a run's map (mesh.ply) to a PNG, headless"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="RUN_DIR", help="a `scvo run` output folder (holds mesh.ply)")
    parser.add_argument("--out", metavar="PNG", help="image to write (default RUN_DIR/mesh.png)")
    parser.add_argument("--size", metavar="WxH", default="640x480", help="size of each panel (default 640x480)")


def run(args: argparse.Namespace) -> int:
    from scvo.cli import CliError
    from scvo.cli._common import check_output_file, parse_size

    size = parse_size(args.size)
    if args.out is not None:
        if not args.out.lower().endswith(".png"):
            raise CliError(f"--out expects a .png file name, got {args.out!r}")
        check_output_file(args.out, "--out")

    from vo.mesh_render import write_mesh_png

    print(write_mesh_png(args.run_dir, size=size, out=args.out))
    return 0
