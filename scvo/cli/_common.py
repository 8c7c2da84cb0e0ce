"""Options shared by every subcommand that reads a sequence.

``add_sequence_arguments(parser)`` adds::

    --depth-scale FLOAT     raw depth units per metre (TUM 5000, millimetres 1000)
    --intrinsics K          "fx,fy,cx,cy" or a file with a 3x3 K (cam.txt)
    --size WxH              output resolution, e.g. 320x256 (K follows; centre crop to the aspect)
    --fps FLOAT             frame rate for image folders/videos without timestamps
    --no-register-depth     keep unregistered depth (7-Scenes) in its own camera
    --skip-unreadable       drop missing/corrupt frames instead of failing

and ``sequence_options(args)`` turns them into keyword arguments for
``sequences.open_sequence`` (only the ones given, so the reader's own defaults apply otherwise).
Nothing heavy is imported here: ``scvo --help`` must stay fast.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

_SIZE_RX = re.compile(r"^\s*(\d+)\s*[xX×]\s*(\d+)\s*$")


class OptionError(ValueError):
    """A command-line value that cannot be used (becomes ``scvo: error: ...``, exit 2)."""


def parse_size(text: str, option: str = "--size") -> tuple[int, int]:
    """"320x256" -> (320, 256) as (W, H)."""
    m = _SIZE_RX.match(str(text))
    if not m:
        raise OptionError(f"{option}: expected WxH such as 320x256, got {text!r}")
    w, h = int(m.group(1)), int(m.group(2))
    if w <= 0 or h <= 0:
        raise OptionError(f"{option}: width and height must be positive, got {text!r}")
    return w, h


def parse_intrinsics(text: str, option: str = "--intrinsics"):
    """"fx,fy,cx,cy" (commas or spaces) or a path to a 3x3 K file -> (3, 3) float64 array."""
    from sequences.errors import SequenceError
    from sequences.intrinsics import as_K, read_K_file

    s = str(text).strip()
    parts = [p for p in re.split(r"[,\s]+", s) if p]
    if len(parts) == 4:
        try:
            values = [float(p) for p in parts]
        except ValueError:
            values = None
        if values is not None:
            try:
                return as_K(values, option)
            except SequenceError as exc:
                raise OptionError(str(exc)) from None
    path = Path(s)
    if path.is_file():
        return read_K_file(path)
    raise OptionError(f"{option}: expected 'fx,fy,cx,cy' or a file with a 3x3 matrix, got {text!r} (no such file)")


def _argparse_type(fn, option):
    def convert(text):
        try:
            return fn(text, option)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc).removeprefix(f"{option}: ")) from None

    convert.__name__ = fn.__name__
    return convert


def _positive_float(text, option):
    try:
        v = float(text)
    except ValueError:
        raise OptionError(f"{option}: expected a number, got {text!r}") from None
    if not v > 0 or v == float("inf"):
        raise OptionError(f"{option}: expected a positive number, got {text!r}")
    return v


def add_sequence_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    g = parser.add_argument_group("reading the sequence")
    g.add_argument("--depth-scale", type=_argparse_type(_positive_float, "--depth-scale"), metavar="FLOAT",
                   help="raw depth units per metre, overriding what is detected (TUM 5000, millimetres 1000)")
    # parsed in sequence_options so that a missing file becomes a one-line error at run time
    g.add_argument("--intrinsics", metavar="K",
                   help="RGB intrinsics 'fx,fy,cx,cy' or a file with a 3x3 K, overriding what is detected")
    g.add_argument("--size", type=_argparse_type(parse_size, "--size"), metavar="WxH",
                   help="output resolution, e.g. 320x256 (centre-cropped to its aspect; K follows)")
    g.add_argument("--fps", type=_argparse_type(_positive_float, "--fps"), metavar="FLOAT",
                   help="frame rate for image folders and videos (default: the video's, else 30)")
    g.add_argument("--no-register-depth", dest="register_depth", action="store_false",
                   help="do not warp unregistered depth (e.g. 7-Scenes) into the RGB camera")
    g.add_argument("--skip-unreadable", action="store_true",
                   help="drop missing or corrupt frames (reported) instead of stopping")
    return parser


def sequence_options(args: argparse.Namespace) -> dict:
    """Keyword arguments for ``sequences.open_sequence`` from the parsed options (only those given)."""
    opts = {}
    if getattr(args, "depth_scale", None) is not None:
        opts["depth_scale"] = args.depth_scale
    if getattr(args, "intrinsics", None) is not None:
        opts["K"] = parse_intrinsics(args.intrinsics)
    if getattr(args, "size", None) is not None:
        opts["size"] = tuple(args.size)
    if getattr(args, "fps", None) is not None:
        opts["fps"] = args.fps
    if getattr(args, "register_depth", True) is False:
        opts["register_depth"] = False
    if getattr(args, "skip_unreadable", False):
        opts["skip_unreadable"] = True
    return opts
