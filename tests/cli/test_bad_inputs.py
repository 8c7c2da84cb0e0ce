"""The bad-input matrix of issue 12: every case of the 191-case audit that did not behave, as a table.

Each bad input must give exactly one line ``scvo: error: ...`` (one-line warnings aside), exit code
2, no traceback, nothing of the user's overwritten, nothing written into an input folder. The audit's
setting: a small synthetic sequence (``scvo synth s --frames 40 --size 160x120 --movers 1``) and a
2-iteration V1 checkpoint, both made once per session (tests/cli/conftest.py); the variants below
are derived from them by rewriting list files and re-encoding images (cheap).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from scvo.cli import main


def _call(capfd, argv) -> tuple[int, str, str]:
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse's own checks (type=...) exit from parse_args
        rc = exc.code
    cap = capfd.readouterr()
    return rc, cap.out, cap.err


def _one_line_error(rc: int, err: str, message: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("scvo: error: ")]
    assert rc == 2, err
    assert "Traceback" not in err
    assert len(errors) == 1 and message in errors[0], err
    # anything else on stderr is a one-line scvo warning (no FFmpeg, libpng or Python source lines)
    assert all(ln.startswith(("scvo: error: ", "scvo: warning: ")) for ln in lines), err
    return errors[0]


def _copy_seq(src: Path, dst: Path) -> Path:
    """A variant of a sequence: list/text files copied (to be edited), image folders linked."""
    dst.mkdir(parents=True)
    for p in src.iterdir():
        if p.is_dir():
            (dst / p.name).symlink_to(p)
        else:
            shutil.copy(p, dst / p.name)
    return dst


def _list_entries(path: Path) -> list[tuple[str, str]]:
    rows = []
    for line in path.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            t, f = line.split(maxsplit=1)
            rows.append((t, f))
    return rows


@pytest.fixture(scope="module")
def bad(audit_root, audit_seq):
    """Bad files and sequence variants, by name."""
    root = audit_root / "bad"
    root.mkdir(exist_ok=True)
    d = {"root": root}
    d["text_ckpt"] = root / "x.ckpt"
    d["text_ckpt"].write_text("hello\n")

    # depth.txt listing 6 of the 40 depth maps
    v = _copy_seq(audit_seq, root / "depth6")
    rows = _list_entries(audit_seq / "depth.txt")
    (v / "depth.txt").write_text("".join(f"{t} {f}\n" for t, f in rows[:6]))
    d["depth6"] = v
    # depth.txt missing one map (39 of 40): a warning with counts, not an error
    v = _copy_seq(audit_seq, root / "depth39")
    (v / "depth.txt").write_text("".join(f"{t} {f}\n" for t, f in rows[:20] + rows[21:]))
    d["depth39"] = v

    # 8-bit depth PNGs (a preview saved as depth)
    v = _copy_seq(audit_seq, root / "depth8")
    (v / "depth8").mkdir()
    lines = []
    for t, f in rows:
        raw = cv2.imread(str(audit_seq / f), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(v / "depth8" / Path(f).name), (raw // 256).astype(np.uint8))
        lines.append(f"{t} depth8/{Path(f).name}\n")
    (v / "depth.txt").write_text("".join(lines))
    d["depth8"] = v

    # JPEG frames, the first one truncated
    v = _copy_seq(audit_seq, root / "truncjpg")
    (v / "rgb_jpg").mkdir()
    lines = []
    for k, (t, f) in enumerate(_list_entries(audit_seq / "rgb.txt")):
        out = v / "rgb_jpg" / (Path(f).stem + ".jpg")
        cv2.imwrite(str(out), cv2.imread(str(audit_seq / f)))
        if k == 0:
            data = out.read_bytes()
            out.write_bytes(data[: len(data) // 2])
        lines.append(f"{t} rgb_jpg/{out.name}\n")
    (v / "rgb.txt").write_text("".join(lines))
    d["truncjpg"] = v

    # an mp4 whose header box (ftyp) is missing: FFmpeg decodes it with 'header damaged' messages
    frames = [cv2.imread(str(audit_seq / f)) for _, f in _list_entries(audit_seq / "rgb.txt")]
    full = root / "clip.mp4"
    writer = cv2.VideoWriter(str(full), cv2.VideoWriter_fourcc(*"mp4v"), 30, (160, 120))
    for im in frames:
        writer.write(im)
    writer.release()
    data = full.read_bytes()
    assert data[4:8] == b"ftyp"
    d["nohead_mp4"] = root / "nohead.mp4"
    d["nohead_mp4"].write_bytes(data[int.from_bytes(data[:4], "big"):])
    d["nohead_cam"] = root / "cam_for_video.txt"
    d["nohead_cam"].write_text((audit_seq / "cam.txt").read_text())

    # trajectories (TUM) against the sequence's ground truth
    gt_rows = [ln.split() for ln in (audit_seq / "groundtruth.txt").read_text().splitlines()
               if ln.strip() and not ln.startswith("#")]

    def write_est(name, edit):
        rows = [list(r) for r in gt_rows]
        edit(rows)
        p = root / name
        p.write_text("# timestamp tx ty tz qx qy qz qw\n" + "".join(" ".join(r) + "\n" for r in rows))
        return p

    d["gt"] = audit_seq / "groundtruth.txt"
    d["dup_est"] = write_est("dup.txt", lambda rows: rows[5].__setitem__(0, rows[4][0]))
    d["quat_est"] = write_est("quat.txt", lambda rows: rows[7].__setitem__(slice(4, 8), ["0", "0", "0", "2"]))
    d["zero_est"] = write_est("zero.txt", lambda rows: rows[3].__setitem__(slice(4, 8), ["0", "0", "0", "0"]))
    d["k22"] = root / "k22.txt"
    d["k22"].write_text("500 0\n0 500\n")
    return d


def _fill(template, ctx: dict, tmp_path: Path) -> list[str]:
    return [str(a).format(tmp=tmp_path, **ctx) for a in template]


# (argv template, the message the one error line must hold); {seq} {ckpt} {tmp} and the names of
# the `bad` fixture are filled in.
CASES = [
    # tracebacks -> one line
    pytest.param(["eval-depth", "{text_ckpt}", "{seq}", "--quiet"], "x.ckpt: not a scvo checkpoint", id="text-ckpt-eval-depth"),
    pytest.param(["export", "{text_ckpt}", "{tmp}/m.onnx"], "x.ckpt: not a scvo checkpoint", id="text-ckpt-export"),
    pytest.param(["depth", "{text_ckpt}", "{seq}", "{tmp}/d", "--no-progress"], "x.ckpt: not a scvo checkpoint", id="text-ckpt-depth"),
    pytest.param(["run", "{seq}", "--checkpoint", "{text_ckpt}", "--out", "{tmp}/r", "--quiet"],
                 "x.ckpt: not a scvo checkpoint", id="text-ckpt-run"),
    pytest.param(["synth", "{tmp}/big", "--size", "100000x100000", "--quiet"], "100000x100000 is too large", id="huge-size-synth"),
    pytest.param(["run", "{seq}", "--size", "100000x100000", "--out", "{tmp}/r", "--quiet"], "100000x100000 is too large",
                 id="huge-size-run"),
    pytest.param(["depth", "{ckpt}", "{seq}", "{tmp}/d", "--device", "potato"], "--device: expected cpu, cuda", id="device-depth"),
    pytest.param(["eval-depth", "{ckpt}", "{seq}", "--device", "potato"], "--device: expected cpu, cuda", id="device-eval-depth"),
    pytest.param(["run", "{seq}", "--checkpoint", "{ckpt}", "--device", "potato", "--out", "{tmp}/r", "--quiet"], "potato",
                 id="device-run"),
    pytest.param(["train", "--data", "{seq}", "--out", "{tmp}/t", "--rerun", "save", "/proc/x.rrd"], "/proc/x.rrd: cannot write there",
                 id="rerun-proc-train"),
    pytest.param(["run", "{seq}", "--out", "{tmp}/r", "--rerun", "save", "/proc/x.rrd", "--quiet"], "/proc/x.rrd", id="rerun-proc-run"),
    pytest.param(["export", "{ckpt}", "/proc/m.onnx"], "/proc/m.onnx: cannot write there", id="export-proc"),
    pytest.param(["eval-depth", "{ckpt}", "{seq}", "--output", "/proc/m.json"], "/proc/m.json: cannot write there",
                 id="eval-depth-output-proc"),
    pytest.param(["pseudo-depth", "{seq}", "--teacher", "synthetic", "--cache-dir", "/proc/x", "--quiet"],
                 "--cache-dir /proc/x: cannot write there", id="pseudo-depth-cache-proc"),
    pytest.param(["eval", "{gt}", "{gt}", "--plot", "/proc/x.png"], "--plot /proc/x.png: cannot write there", id="eval-plot-proc"),
    # silently accepted -> refused
    pytest.param(["eval-depth", "{ckpt}", "{depth6}", "--quiet"], "only 6 of the 40 images in rgb.txt have a depth map",
                 id="depth-txt-6-of-40"),
    pytest.param(["eval-depth", "{ckpt}", "{depth8}", "--quiet"], "an 8-bit depth image", id="depth-8-bit"),
    pytest.param(["depth", "{ckpt}", "{truncjpg}", "{tmp}/d", "--no-progress"], "truncated JPEG", id="truncated-jpeg"),
    pytest.param(["depth", "{ckpt}", "{nohead_mp4}", "{tmp}/d", "--intrinsics", "{nohead_cam}", "--no-progress"],
                 "nohead.mp4: damaged or truncated video: FFmpeg reports", id="mp4-missing-header"),
    pytest.param(["eval", "{dup_est}", "{gt}"], "dup.txt:7: timestamp", id="trajectory-duplicate-stamps"),
    pytest.param(["eval", "{quat_est}", "{gt}"], "quat.txt:9: the quaternion (qx qy qz qw) has norm 2", id="quaternion-not-unit"),
    pytest.param(["eval", "{zero_est}", "{gt}"], "zero.txt:5: the quaternion (qx qy qz qw) has zero norm", id="quaternion-zero"),
    pytest.param(["depth", "{ckpt}", "{seq}", "{tmp}/d", "--intrinsics", "{k22}"], "k22.txt: not a 3x3 matrix (found 4 numbers in 2x2)",
                 id="K-2x2"),
]


@pytest.mark.parametrize("template, message", CASES)
def test_bad_input_is_one_line_exit_2(template, message, bad, audit_seq, audit_ckpt, tmp_path, capfd):
    ctx = {k: v for k, v in bad.items()} | {"seq": audit_seq, "ckpt": audit_ckpt}
    rc, _, err = _call(capfd, _fill(template, ctx, tmp_path))
    _one_line_error(rc, err, message)
    # a failing command leaves no output behind that looks like one
    for name in ("big", "d", "r", "t", "m.onnx", "m.pt"):
        assert not (tmp_path / name).exists(), f"{name} left behind"


def test_duplicate_stamps_error_names_both_lines(bad, capfd):
    rc, _, err = _call(capfd, ["eval", bad["dup_est"], bad["gt"]])
    line = _one_line_error(rc, err, "is not after the previous one")
    assert "on line 6, a repeated timestamp" in line


def test_resume_from_a_text_checkpoint(tmp_path, capfd):
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "last.ckpt").write_text("hello\n")
    rc, _, err = _call(capfd, ["train", "--out", tmp_path / "r", "--resume"])
    _one_line_error(rc, err, "last.ckpt: not a scvo checkpoint")


def test_failed_train_leaves_no_folder_and_v3_without_teacher_says_what_to_do(audit_seq, tmp_path, capfd):
    rc, _, err = _call(capfd, ["train", "--data", audit_seq, "--out", tmp_path / "r", "--size", "64x64", "--quiet"])
    _one_line_error(rc, err, "--mode v3 needs pseudo-depth: name a teacher with --pseudo-depth SPEC")
    assert "--mode v1" in err and not (tmp_path / "r").exists()
    # a data error found by the trainer (every frame filtered as static): no empty run folder either
    rc, _, err = _call(capfd, ["train", "--data", audit_seq, "--out", tmp_path / "r", "--mode", "v1", "--size", "64x64",
                               "--workers", "0", "--device", "cpu", "--cache-dir", tmp_path / "frames",
                               "--set", "data.static_filter.min_motion=1000", "--quiet"])
    _one_line_error(rc, err, "no training snippets")
    assert not (tmp_path / "r").exists()
    # ... but a folder that existed before is left as it was
    (tmp_path / "r").mkdir()
    (tmp_path / "r" / "notes.txt").write_text("mine")
    rc, _, err = _call(capfd, ["train", "--data", audit_seq, "--out", tmp_path / "r", "--size", "64x64", "--quiet"])
    assert rc == 2 and (tmp_path / "r" / "notes.txt").read_text() == "mine"


def test_warnings_are_one_line(bad, audit_ckpt, capfd):
    """A depth.txt missing 1 of 40 maps: the run goes on with a one-line warning that gives the counts
    (Python's default would add the file, line and source line of the warnings.warn call)."""
    rc, out, err = _call(capfd, ["eval-depth", audit_ckpt, bad["depth39"], "--frames", "0:2", "--quiet", "--json"])
    assert rc == 0, err
    warning = [ln for ln in err.splitlines() if ln.strip()]
    assert len(warning) == 1 and warning[0].startswith("scvo: warning: ")
    assert "1 of the 40 images in rgb.txt have no depth map" in warning[0] and "39 frames left" in warning[0]


def test_export_names_files_by_format_and_refuses_existing(audit_ckpt, tmp_path, capfd):
    out = tmp_path / "m.onnx"
    rc, stdout, err = _call(capfd, ["export", audit_ckpt, out, "--format", "torchscript", "--no-verify"])
    assert rc == 0, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.pose.pt", "m.pt"]  # no TorchScript in m.onnx
    assert "m.pt" in stdout and "m.pose.pt" in stdout
    before = (tmp_path / "m.pt").stat().st_mtime_ns
    rc, _, err = _call(capfd, ["export", audit_ckpt, out, "--format", "torchscript", "--no-verify"])
    _one_line_error(rc, err, "m.pt: exists; pass --overwrite")
    assert (tmp_path / "m.pt").stat().st_mtime_ns == before
    rc, _, err = _call(capfd, ["export", audit_ckpt, tmp_path / "m", "--format", "torchscript", "--no-verify", "--overwrite"])
    assert rc == 0, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.pose.pt", "m.pt"]  # no temporary files either


def test_depth_folder_of_another_checkpoint_is_refused(audit_ckpt, audit_ckpt2, audit_seq, tmp_path, capfd):
    out = tmp_path / "d"
    rc, _, err = _call(capfd, ["depth", audit_ckpt, audit_seq, out, "--frames", "0:2", "--no-progress", "--device", "cpu"])
    assert rc == 0, err
    info = (out / "depth_info.yaml").read_text()
    maps = sorted(p.name for p in (out / "depth").iterdir())
    rc, _, err = _call(capfd, ["depth", audit_ckpt2, audit_seq, out, "--frames", "0:4", "--no-progress", "--device", "cpu"])
    line = _one_line_error(rc, err, "holds depth from checkpoint")
    assert str(audit_ckpt) in line and "other.ckpt" in line and "--overwrite" in line
    assert (out / "depth_info.yaml").read_text() == info and sorted(p.name for p in (out / "depth").iterdir()) == maps
    # the same checkpoint resumes (frames 2, 3 added)
    rc, _, err = _call(capfd, ["depth", audit_ckpt, audit_seq, out, "--frames", "0:4", "--no-progress", "--device", "cpu"])
    assert rc == 0 and len(list((out / "depth").iterdir())) == 4, err
    assert yaml.safe_load((out / "depth_info.yaml").read_text())["checkpoint"] == str(audit_ckpt)


@pytest.mark.parametrize("case", ["missing-maps", "synthetic-on-real"])
def test_failing_pseudo_depth_writes_nothing_into_the_input(case, audit_seq, tmp_path, capfd, monkeypatch):
    monkeypatch.setenv("SCVO_CACHE_DIR", str(tmp_path / "user"))
    if case == "missing-maps":
        (tmp_path / "maps").mkdir()
        seq, argv, message = audit_seq, ["--teacher", f"folder:{tmp_path / 'maps'}"], "40 of 40 frames have no map"
    else:  # a sequence without the generator's pseudo_depth/ folder
        seq = tmp_path / "real"
        seq.mkdir()
        for name in ("rgb.txt", "cam.txt"):
            shutil.copy(audit_seq / name, seq / name)
        (seq / "rgb").symlink_to(audit_seq / "rgb")
        argv, message = ["--teacher", "synthetic"], "does not exist"
    before = sorted(p.name for p in seq.iterdir())
    rc, _, err = _call(capfd, ["pseudo-depth", seq, *argv, "--quiet"])
    _one_line_error(rc, err, message)
    assert sorted(p.name for p in seq.iterdir()) == before and not (seq / "pseudo_depth_cache").exists()
    assert not (tmp_path / "user").exists()  # nor a half cache in the user's cache folder


def test_disk_full_while_writing_last_ckpt(tmpfs, audit_seq, audit_root, capfd):
    """A 400 MB disk: room for one training last.ckpt (322 MB at 64x64 with Adam state), not two."""
    from depth.checkpoint import load_checkpoint

    with tmpfs("400m") as disk:
        out = disk / "run"
        rc, _, err = _call(capfd, [
            "train", "--data", audit_seq, "--out", out, "--mode", "v1", "--iterations", "3", "--checkpoint-every", "1",
            "--size", "64x64", "--batch-size", "2", "--workers", "0", "--device", "cpu", "--threads", "1",
            "--val-split", "none", "--cache-dir", audit_root / "frames", "--set", "data.static_filter.measure=none",
            "--set", "optim.val_every=0", "--set", "optim.keep_last=0", "--quiet"])
        line = _one_line_error(rc, err, "last.ckpt: could not write the checkpoint")
        assert "the previous last.ckpt is unchanged" in line
        # the previous checkpoint survived, whole, and no temporary file is left
        assert load_checkpoint(out / "last.ckpt", build=False).extra["iteration"] == 1
        assert not [p for p in out.iterdir() if p.name.startswith(".")]


# --- help text and speed -----------------------------------------------------------------------


def _subcommand_helps() -> dict[str, str]:
    from scvo.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    return {name: p.format_help() for name, p in sub.choices.items()}


def test_help_examples_on_their_own_lines_and_no_stray_backslashes():
    for name, text in _subcommand_helps().items():
        assert "\\" not in text, f"scvo {name} --help shows a backslash"
        assert "Example: scvo" not in text, f"scvo {name}: an example run into the text"
        # a docstring's "Examples:" block keeps one command a line (RawDescriptionHelpFormatter)
        if "Examples:" in text:
            block = text.split("Examples:", 1)[1].split("\n\n", 1)[0]
            assert all(ln.startswith("  scvo ") for ln in block.strip("\n").splitlines()), (name, block)


def test_help_defaults_are_the_dataclass_defaults():
    """Help texts restate defaults (building the parser imports nothing heavy); they must be the
    library's. Table: command -> option -> the default's value in the dataclass."""
    from sequences.synth import SynthConfig
    from training.config import TrainConfig
    from training.depth_metrics import MIN_DEPTH
    from training.pseudo_depth import PseudoDepthConfig

    from scvo.cli import demo

    t, s = TrainConfig(), SynthConfig()
    expected = {
        "train": {
            "--iterations": t.optim.iterations, "--size": f"{t.model.width}x{t.model.height}",
            "--batch-size": t.optim.batch_size, "--lr": t.optim.lr, "--frame-skip": t.data.frame_skip,
            "--workers": t.data.num_workers, "--val-fraction": t.data.val_fraction, "--val-every": t.optim.val_every,
            "--log-every": t.optim.log_every,
            "--device": t.optim.device,
        },
        "synth": {"--frames": s.frames, "--size": f"{s.width}x{s.height}", "--movers": s.movers, "--seed": s.seed,
                  "--fps": s.fps},
        "demo": {"--frames": demo.DEMO_FRAMES, "--size": f"{s.width}x{s.height}", "--movers": s.movers, "--seed": s.seed},
        "pseudo-depth": {"--device": PseudoDepthConfig().device},
        "eval-depth": {"--min-depth": MIN_DEPTH},
    }
    import re

    from scvo.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for command, options in expected.items():
        actions = {opt: a for a in sub.choices[command]._actions for opt in a.option_strings}
        for option, value in options.items():
            m = re.search(r"default:? ([^\s,;)]+)", actions[option].help)
            assert m, f"scvo {command} {option}: help states no default"
            stated = m.group(1)
            if isinstance(value, float) and not isinstance(value, bool):
                assert float(stated) == value, (command, option, stated, value)
            else:
                assert stated == str(value), (command, option, stated, value)


def test_help_and_error_paths_do_not_import_torch(tmp_path):
    """`scvo --help` and the common error paths (missing files, bad options) answer without importing
    torch, open3d or rerun (each takes seconds to import); measured with -X importtime in the report."""
    script = f"""
import sys
from scvo.cli import main
calls = [
    ["--help"], ["eval", "--help"], ["run", "--help"],
    ["depth", "{tmp_path}/missing.ckpt", "{tmp_path}", "{tmp_path}/o"],
    ["eval-depth", "{tmp_path}/missing.ckpt", "{tmp_path}"],
    ["export", "{tmp_path}/missing.ckpt", "{tmp_path}/m.onnx"],
    ["train", "--data", "{tmp_path}/missing", "--out", "{tmp_path}/t"],
    ["train", "--data", "{tmp_path}", "--out", "{tmp_path}/t", "--preset", "nope"],
    ["synth", "{tmp_path}/s", "--size", "100000x100000"],
    ["pseudo-depth", "{tmp_path}/missing", "--teacher", "synthetic"],
    ["demo", "--frames", "x"],
    ["eval", "{tmp_path}/missing.txt", "{tmp_path}/gt.txt"],
    ["eval", "{tmp_path}/gt.txt", "{tmp_path}/gt.txt"],
]
for argv in calls:
    try:
        rc = main(argv)
    except SystemExit as exc:
        rc = exc.code
    heavy = [m for m in ("torch", "open3d", "rerun") if m in sys.modules]
    if argv[0] == "eval":  # evaluating trajectories needs numpy, not OpenCV or scipy.spatial
        heavy += [m for m in ("cv2", "scipy.spatial") if m in sys.modules]
    print("ROW", argv[0], rc, ",".join(heavy) or "-", file=sys.__stdout__)
"""
    (tmp_path / "gt.txt").write_text("".join(f"{t}.0 {t * 0.1} 0 0 0 0 0 1\n" for t in range(10)))
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    rows = [ln.split()[1:] for ln in r.stdout.splitlines() if ln.startswith("ROW ")]
    assert len(rows) == 13, r.stdout + r.stderr
    for row in rows:
        assert row[-1] == "-", f"scvo {row[0]} imported {row[-1]}"
        assert row[-2] in ("0", "2"), row
    assert "Traceback" not in r.stderr


def test_sigterm_is_handled_like_ctrl_c(tmp_path):
    """SIGTERM (timeout, docker, Slurm) stops a command as Ctrl-C does: one line, exit 143, and no
    half-written output that looks complete (scvo synth writes sequence.yaml last)."""
    import signal
    import time

    out = tmp_path / "s"
    proc = subprocess.Popen([sys.executable, "-m", "scvo", "synth", str(out), "--frames", "300", "--size", "64x48",
                             "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if (out / "rgb").is_dir() and any((out / "rgb").iterdir()):
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143, err
    assert err.strip().splitlines()[-1] == "scvo: interrupted (SIGTERM)" and "Traceback" not in err
    assert not (out / "sequence.yaml").exists()


def test_library_bounds_sizes_too(tmp_path):
    """run_vo()/generate_sequence() users get the CLI's bounds: a huge size fails before any allocation
    or folder (the audit's synth left empty folders after a MemoryError)."""
    from sequences import SequenceError, open_sequence
    from sequences.synth import SynthConfig, generate_sequence

    with pytest.raises(ValueError, match="100000x100000 is too large"):
        generate_sequence(tmp_path / "big", SynthConfig(width=100000, height=100000), progress=False)
    assert not (tmp_path / "big").exists()
    with pytest.raises(SequenceError, match="option size: 100000x100000 is too large"):
        open_sequence(tmp_path, size=(100000, 100000))


def test_train_refuses_guessed_intrinsics_like_run(audit_seq, tmp_path, capfd):
    """One rule for guessed intrinsics in run, adapt and train, enforced in the library (training's
    data builder): a sequence that states no K is refused unless --guess-intrinsics."""
    seq = _copy_seq(Path(audit_seq), tmp_path / "no_k")
    for name in ("cam.txt", "sequence.yaml"):
        (seq / name).unlink(missing_ok=True)
    argv = ["train", "--data", seq, "--out", tmp_path / "r", "--mode", "v1", "--size", "64x64", "--iterations", "1",
            "--workers", "0", "--device", "cpu", "--cache-dir", tmp_path / "frames", "--set", "data.static_filter.measure=none",
            "--quiet"]
    rc, _, err = _call(capfd, argv)
    line = _one_line_error(rc, err, "no intrinsics found")
    assert "training needs them" in line and "--guess-intrinsics" in line and "options: {K:" in line
    assert not (tmp_path / "r").exists()
    rc, _, err = _call(capfd, [*argv, "--guess-intrinsics"])
    assert rc == 0, err
    assert (tmp_path / "r" / "model.ckpt").exists()
