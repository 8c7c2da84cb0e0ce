"""Every `scvo ...` command in the README's bash blocks parses as written (the argument parser of
its subcommand accepts it), and the quick ones that need only shipped files run."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from scvo.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]


def readme_commands() -> list[str]:
    """The scvo invocations of the README's ```bash blocks: continuation lines joined, comments and
    `&&` chains split, `.venv/bin/` and `torchrun ... -m` prefixes dropped."""
    text = (ROOT / "README.md").read_text()
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split(" #", 1)[0].strip()
            for part in line.split("&&"):
                words = shlex.split(part)
                if "-m" in words and words[0] in ("torchrun", "python", "python3"):
                    words = words[words.index("-m") + 1:]
                if words and words[0].endswith("scvo"):
                    commands.append(shlex.join(["scvo", *words[1:]]))
    return commands


COMMANDS = readme_commands()


def test_the_readme_has_commands_for_every_subcommand():
    used = {shlex.split(c)[1] for c in COMMANDS if len(shlex.split(c)) > 1}
    assert {"run", "demo", "synth", "eval", "train", "adapt", "pseudo-depth", "eval-depth", "export"} <= used


@pytest.mark.parametrize("command", COMMANDS)
def test_readme_command_parses(command):
    argv = shlex.split(command)[1:]
    try:
        build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse's way of refusing
        pytest.fail(f"README command does not parse ({exc.code}): {command}")


def test_readme_eval_depth_of_the_shipped_model_runs(tmp_path, shared_data, capsys):
    """The README's eval-depth line on the shipped model (7-Scenes held-out frames, a few of them)."""
    from scvo.cli import main

    line = next(c for c in COMMANDS if c.startswith("scvo eval-depth depth/weights/"))
    argv = shlex.split(line)[1:]
    argv[1] = str(ROOT / argv[1])
    argv[2] = str(shared_data / Path(argv[2]).name)
    argv[argv.index("--figure") + 1] = str(tmp_path / "depth.png")
    argv[argv.index("--frames") + 1] = "400:404"
    assert main([*argv, "--device", "cpu", "--quiet"]) == 0
    assert (tmp_path / "depth.png").is_file()
