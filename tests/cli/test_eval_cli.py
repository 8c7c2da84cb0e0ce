"""`scvo eval`: JSON and table output, plots, errors (one stderr line, exit 2), and the numbers of
the `evo_ape` / `evo_rpe` commands users run (relative tolerance 1e-6)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from scvo.cli import main

EVO_BIN = Path(sys.executable).parent


def _close(a, b):
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-12)


@pytest.fixture(scope="module")
def tdir(shared_data):
    return shared_data / "trajectories"


def _json(capsys, argv):
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1  # exactly one JSON object on stdout
    return json.loads(out)


def test_json_output_schema(tdir, capsys):
    d = _json(capsys, ["eval", str(tdir / "freiburg1_xyz-rgbdslam.txt"), str(tdir / "freiburg1_xyz-groundtruth.txt"), "--json"])
    assert set(d["ate"]) >= {"rmse", "mean", "median", "max"}
    assert set(d["rpe"]) >= {"trans_rmse", "rot_rmse_deg"}
    assert d["matched"] == 786 and d["align"] == "se3" and d["scale"] == 1.0
    assert d["max_diff"] == 0.02 and d["rpe_delta"] == 1 and d["rpe_unit"] == "frames"
    assert d["ate"]["rmse"] == pytest.approx(0.013473, abs=1e-6)


def _run_evo(cmd: list[str], tmp_path: Path) -> dict:
    from evo.tools import file_interface

    res = tmp_path / f"{cmd[0]}.zip"
    env = dict(os.environ, HOME=str(tmp_path), MPLBACKEND="Agg")  # evo writes ~/.evo settings
    subprocess.run([str(EVO_BIN / cmd[0]), *cmd[1:], "--save_results", str(res), "--no_warnings"],
                   check=True, env=env, capture_output=True, timeout=120)
    return file_interface.load_res_file(str(res)).stats


def test_equals_evo_ape_and_evo_rpe_commands(tdir, tmp_path, capsys):
    """Monocular ORB-SLAM keyframes on fr2_desk, Sim(3), 0.02 s window, RPE over 10 frames."""
    est, gt = str(tdir / "fr2_desk_ORB_kf_mono.txt"), str(tdir / "fr2_desk_groundtruth.txt")
    d = _json(capsys, ["eval", est, gt, "--align", "sim3", "--max-diff", "0.02", "--rpe-delta", "10", "--json"])
    ape = _run_evo(["evo_ape", "tum", gt, est, "-as", "--t_max_diff", "0.02"], tmp_path)
    for key in ("rmse", "mean", "median", "max", "std"):
        assert _close(d["ate"][key], ape[key]), (key, d["ate"][key], ape[key])
    rpe_t = _run_evo(["evo_rpe", "tum", gt, est, "-as", "--t_max_diff", "0.02", "--delta", "10",
                      "--delta_unit", "f", "--pose_relation", "trans_part"], tmp_path)
    rpe_r = _run_evo(["evo_rpe", "tum", gt, est, "-as", "--t_max_diff", "0.02", "--delta", "10",
                      "--delta_unit", "f", "--pose_relation", "angle_deg"], tmp_path)
    assert _close(d["rpe"]["trans_rmse"], rpe_t["rmse"]) and _close(d["rpe"]["trans_mean"], rpe_t["mean"])
    assert _close(d["rpe"]["rot_rmse_deg"], rpe_r["rmse"]) and _close(d["rpe"]["rot_mean_deg"], rpe_r["mean"])


def test_kitti_table_and_plot(tdir, tmp_path, capsys):
    png = tmp_path / "kitti.png"
    argv = ["eval", str(tdir / "KITTI_00_ORB.txt"), str(tdir / "KITTI_00_gt.txt"), "--gt-times",
            str(tdir / "KITTI_00_gt_times.txt"), "--rpe-unit", "seconds", "--rpe-delta", "1", "--plot", str(png)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "by index" in out and "4541 poses" in out and "delta 1 s" in out
    assert "ATE [m]" in out and "1.303450" in out and "RPE rot [deg]" in out
    assert png.is_file() and png.stat().st_size > 20_000


def test_table_states_the_association_window(tdir, capsys):
    assert main(["eval", str(tdir / "freiburg1_xyz-ORB_kf_mono.txt"), str(tdir / "freiburg1_xyz-groundtruth.txt"),
                 "--align", "sim3", "--max-diff", "0.01"]) == 0
    out = capsys.readouterr().out
    assert "max_diff 0.01 s" in out and "Sim(3) Umeyama, scale" in out and "32 poses" in out


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--align", "affine"], "invalid choice: 'affine'"),
        (["--rpe-delta", "100000"], "leaves no pose pair"),
        (["--rpe-delta", "1.5"], "whole number"),
        (["--max-diff", "-1"], "max_diff"),
        (["--plot", "out.pdf"], "expects a .png"),
        (["--offset", "1000"], "no poses match within max_diff 0.02 s"),
    ],
)
def test_errors_are_one_line_and_exit_2(tdir, capsys, extra, message):
    argv = ["eval", str(tdir / "freiburg1_xyz-rgbdslam.txt"), str(tdir / "freiburg1_xyz-groundtruth.txt"), *extra]
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse usage errors
        rc = exc.code
    captured = capsys.readouterr()
    assert rc == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("scvo: error:") and message in lines[0], captured.err
    assert captured.out == ""


def test_file_errors_name_the_file(tdir, tmp_path, capsys):
    bad = tmp_path / "bad.txt"
    bad.write_text("1.0 0 0 0 0 0 0 1\n2.0 0 0 zero 0 0 0 1\n")
    for est, message in [(tmp_path / "missing.txt", "missing.txt: file not found"), (bad, "bad.txt:2: not a number")]:
        assert main(["eval", str(est), str(tdir / "freiburg1_xyz-groundtruth.txt")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("scvo: error:") and message in err[0]
    assert main(["eval", str(tdir / "KITTI_00_ORB.txt"), str(tdir / "KITTI_00_gt.txt"), "--rpe-unit", "seconds"]) == 2
    assert "needs timestamps" in capsys.readouterr().err


def test_help_states_the_library_defaults(capsys):
    """The parser restates the defaults in its help (to stay import-light); they must be the library's."""
    from scvo.cli import eval as eval_cli
    from sequences import evaluation as ev

    with pytest.raises(SystemExit) as exc:
        main(["eval", "--help"])
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert f"(default {ev.DEFAULT_ALIGN};" in text
    assert f"(default {ev.DEFAULT_MAX_DIFF:g}, the TUM convention" in text
    assert f"(default {ev.DEFAULT_OFFSET:g})" in text and f"(default {ev.DEFAULT_RPE_DELTA:g})" in text
    assert f"(default {ev.DEFAULT_RPE_UNIT})" in text and f"(default {ev.DEFAULT_RPE_REL_TOL:g})" in text
    assert eval_cli._ALIGN_MODES == ev.ALIGN_MODES and eval_cli._RPE_UNITS == ev.RPE_UNITS
