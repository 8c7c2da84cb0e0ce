"""scvo.cli._common: the options every sequence-reading subcommand shares."""

import argparse

import numpy as np
import pytest

from scvo.cli import _Parser
from scvo.cli._common import OptionError, add_sequence_arguments, parse_intrinsics, parse_size, sequence_options


def _parser():
    p = _Parser(prog="scvo test")
    p.add_argument("seq")
    add_sequence_arguments(p)
    return p


def test_parse_size():
    assert parse_size("320x256") == (320, 256)
    assert parse_size(" 640X480 ") == (640, 480)
    for bad in ["320", "320x", "x256", "0x10", "-3x4", "axb", "320x256x3"]:
        with pytest.raises(OptionError, match="--size"):
            parse_size(bad)


def test_parse_intrinsics(tmp_path):
    np.testing.assert_allclose(parse_intrinsics("500,501,320,240"), [[500, 0, 320], [0, 501, 240], [0, 0, 1]])
    np.testing.assert_allclose(parse_intrinsics("500 501 320 240")[1, 1], 501)
    cam = tmp_path / "cam.txt"
    cam.write_text("585 0 320\n0 585 240\n0 0 1\n")
    assert parse_intrinsics(str(cam))[0, 0] == 585
    with pytest.raises(OptionError, match="no such file"):
        parse_intrinsics(str(tmp_path / "missing.txt"))
    with pytest.raises(OptionError, match="focal lengths must be positive"):
        parse_intrinsics("-1,1,1,1")


def test_sequence_options_only_what_was_given(tmp_path):
    args = _parser().parse_args(["seq"])
    assert sequence_options(args) == {}
    args = _parser().parse_args(
        ["seq", "--depth-scale", "1000", "--intrinsics", "500,500,320,240", "--size", "320x256", "--fps", "15",
         "--no-register-depth", "--skip-unreadable"]
    )
    opts = sequence_options(args)
    assert opts.pop("K")[0, 0] == 500
    assert opts == {"depth_scale": 1000.0, "size": (320, 256), "fps": 15.0, "register_depth": False, "skip_unreadable": True}


@pytest.mark.parametrize("argv, needle", [(["--size", "320by256"], "--size: expected WxH"), (["--depth-scale", "-5"], "--depth-scale"), (["--fps", "abc"], "--fps")])
def test_bad_values_are_one_line_usage_errors(capsys, argv, needle):
    with pytest.raises(SystemExit) as exc:
        _parser().parse_args(["seq", *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("scvo: error: argument") and needle in err and len(err.strip().splitlines()) == 1


def test_options_open_a_real_sequence(shared_data):
    from sequences import open_sequence

    args = _parser().parse_args([str(shared_data / "7scenes_redkitchen_0-499"), "--size", "160x128", "--depth-scale", "1000", "--no-register-depth"])
    seq = open_sequence(args.seq, **sequence_options(args), end=2)
    assert seq.size == (160, 128) and seq.describe()["depth"] == "raw" and seq.describe()["depth_scale_source"] == "option depth_scale"


def test_bad_intrinsics_reach_the_cli_as_one_line(tmp_path, capsys):
    # a subcommand's run() calls sequence_options: scvo.cli.main turns this ValueError into
    # "scvo: error: ..." and exit 2
    args = argparse.Namespace(intrinsics=str(tmp_path / "nope.txt"))
    with pytest.raises(ValueError, match="--intrinsics: expected 'fx,fy,cx,cy' or a file"):
        sequence_options(args)
