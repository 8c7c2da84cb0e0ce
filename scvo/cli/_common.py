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
    return check_image_size(w, h, option)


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


def check_image_size(w: int, h: int, option: str = "--size", minimum: int = 1) -> tuple[int, int]:
    """(W, H) within scvo_base.limits' bounds, else an OptionError naming the option."""
    from scvo_base.limits import check_image_size as check

    try:
        return check(w, h, option, minimum)
    except ValueError as exc:
        raise OptionError(str(exc)) from None


def require_sequence_path(text: str) -> None:
    """A missing sequence folder/file as a one-line error, before anything heavy is imported."""
    if not Path(text).exists():
        raise OptionError(f"{text}: no such file or folder")


def require_checkpoint_path(text: str) -> None:
    """A missing checkpoint as a one-line error, before torch is imported (torch takes seconds)."""
    p = Path(text)
    if not p.exists():
        raise OptionError(f"{text}: checkpoint file not found")
    if p.is_dir():
        raise OptionError(f"{text}: is a folder, expected a checkpoint file")


def check_device(text: str | None, option: str = "--device") -> str | None:
    """cpu | cuda | cuda:N | mps | auto, checked by spelling before torch is imported (whether the
    device exists is torch's to say, later)."""
    if text is None:
        return None
    if not re.fullmatch(r"auto|cpu|mps|cuda(:\d+)?", str(text).strip()):
        raise OptionError(f"{option}: expected cpu, cuda, cuda:N or auto, got {text!r}")
    return str(text).strip()


def check_output_file(text: str, option: str) -> Path:
    """A file a command will write: its folder must be creatable and writable (checked now, so that
    a bad place fails before the work, not after it)."""
    import os

    path = Path(text)
    if path.is_dir():
        raise OptionError(f"{option} {text}: is a folder, expected a file name")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK) or _is_pseudo_fs(parent):
        raise OptionError(f"{option} {text}: cannot write there ({parent} is not a writable folder)")
    return path


def check_output_folder(text: str, option: str) -> Path:
    """A folder a command will write into: it, or its nearest existing parent, must be a writable
    folder (checked before the work)."""
    import os

    path = Path(text)
    if path.exists() and not path.is_dir():
        raise OptionError(f"{option} {text}: exists and is not a folder")
    parent = path
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK) or _is_pseudo_fs(parent):
        raise OptionError(f"{option} {text}: cannot write there ({parent} is not a writable folder)")
    return path


def _is_pseudo_fs(path: Path) -> bool:
    # /proc and /sys pass os.access for root but refuse new files
    resolved = path.resolve()
    return any(resolved == Path(r) or Path(r) in resolved.parents for r in ("/proc", "/sys"))


def parse_set_items(items: list[str] | None) -> dict:
    """``--set KEY=VALUE`` items (repeatable) -> {dotted key: value parsed as YAML}; the one parser
    every command's --set uses. A malformed item is an OptionError naming it."""
    import yaml

    out = {}
    for item in items or []:
        key, sep, text = str(item).partition("=")
        if not sep or not key.strip():
            raise OptionError(f"--set: expected KEY=VALUE such as keyframes.max_rotation_deg=5, got {item!r}")
        try:
            out[key.strip()] = yaml.safe_load(text)
        except yaml.YAMLError:
            raise OptionError(f"--set {key.strip()}: cannot parse the value {text!r} (YAML syntax expected)") from None
    return out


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
