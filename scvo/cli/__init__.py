"""`scvo` entry point: one thin module per subcommand.

Each subcommand module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``.
Modules import nothing heavy at top level (torch, open3d, ...) so that ``scvo --help`` stays fast;
they import the libraries inside ``run``.

Errors a user can fix (bad input, missing files) are ``ValueError``/``OSError`` subclasses raised by
the libraries; they become one line on stderr, ``scvo: error: ...``, and exit code 2. Anything else
is a bug and keeps its traceback. ``SCVO_DEBUG=1`` shows tracebacks for every error.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# Order is the order shown in `scvo --help`.
SUBCOMMANDS = [
    "run",
    "demo",
    "synth",
    "eval",
    "render",
    "train",
    "adapt",
    "eval_depth",
    "pseudo_depth",
    "depth",
    "export",
]

EXIT_USAGE = 2


class CliError(Exception):
    """An error in how the command was called (exit code 2)."""


class _Parser(argparse.ArgumentParser):
    # argparse prints usage plus "prog: error: ..."; the contract is one line "scvo: error: ...".
    def error(self, message: str):  # noqa: D401
        print(f"scvo: error: {message} (see '{self.prog} --help')", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


def _load(name: str):
    return importlib.import_module(f"scvo.cli.{name}")


def build_parser() -> argparse.ArgumentParser:
    from scvo import __version__

    parser = _Parser(prog="scvo", description="SC-DepthV3 visual odometry: train, run, evaluate.",
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"scvo {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in SUBCOMMANDS:
        try:
            module = _load(name)
        except ModuleNotFoundError as exc:
            if exc.name == f"scvo.cli.{name}":
                continue  # subcommand not built yet
            raise
        # module docstrings are laid out by hand (examples one a line): keep their line breaks
        p = sub.add_parser(module.NAME, help=module.HELP, description=module.__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


class _TermAsInterrupt:
    """SIGTERM (what timeout, docker and Slurm send) handled like Ctrl-C: KeyboardInterrupt, so that
    every command cleans up as it does for Ctrl-C (exit 143 instead of 130). Commands that stop more
    gently (scvo run: at the next frame) install their own handler while they run."""

    def __init__(self):
        import signal
        import threading

        self.came = False
        self._previous = None
        if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGTERM) == signal.SIG_DFL:
            self._previous = signal.signal(signal.SIGTERM, self._handler)

    def _handler(self, signum, frame):
        self.came = True
        raise KeyboardInterrupt

    def restore(self) -> None:
        import signal

        if self._previous is not None:
            signal.signal(signal.SIGTERM, self._previous)
            self._previous = None


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Warnings as ``scvo: warning: ...`` on one line (Python's default adds the file, line number
    and the source line that raised it, which say nothing to a user)."""
    try:
        (file or sys.stderr).write(f"scvo: warning: {' '.join(str(message).split())}\n")
    except OSError:
        pass


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "_run", None) is None:
        parser.print_help()
        return EXIT_USAGE
    debug = os.environ.get("SCVO_DEBUG", "") not in ("", "0")
    import warnings

    saved_show = warnings.showwarning
    if not debug:
        warnings.showwarning = _one_line_warning
    term = _TermAsInterrupt()
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print("scvo: interrupted" + (" (SIGTERM)" if term.came else ""), file=sys.stderr)
        return 143 if term.came else 130
    except Exception as exc:
        if term.came and not debug:  # SIGTERM inside a C extension's import surfaces as ImportError & co.
            print("scvo: interrupted (SIGTERM)", file=sys.stderr)
            return 143
        if debug or not isinstance(exc, (CliError, ValueError, OSError)):
            raise
        msg = str(exc) or exc.__class__.__name__
        msg = " ".join(msg.split())  # one line
        print(f"scvo: error: {msg}", file=sys.stderr)
        return EXIT_USAGE
    finally:
        warnings.showwarning = saved_show
        term.restore()
