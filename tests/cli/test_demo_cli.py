"""`scvo demo`: writes where --out says, --no-masks beside (not over) the masked run, every printed
figure explained with the direction that is good."""

from __future__ import annotations

import pytest

from scvo.cli import main
from scvo.cli import demo


def test_explain_says_what_each_figure_means_and_which_way_is_good():
    metrics = {
        "ate": {"rmse": 0.0123}, "evaluation": {"align": "se3", "matched": 40},
        "map": {"accuracy_mean_cm": 1.5, "completion_mean_cm": 80.0, "recall": 0.4, "threshold_cm": 5.0,
                "mover_fraction": 0.02},
    }
    text = "\n".join(demo.explain(metrics, masks=False))
    assert "ATE RMSE 1.23 cm" in text and "completion 80.00 cm" in text and "recall 40.0 %" in text
    for figure in ("ATE", "accuracy", "completion", "mover contamination"):
        line = next(ln for ln in text.splitlines() if figure in ln)
        assert "lower is better" in line, line
    assert "higher is better" in next(ln for ln in text.splitlines() if "recall" in ln)
    assert "walls never seen" in text and "in-sample" in text and "compare with OUT/run" in text


def test_defaults_and_folders(tmp_path):
    from sequences.synth import SynthConfig

    assert demo.DEFAULT_OUT == "scvo_demo"  # relative: in the current folder (and in .gitignore)
    assert demo.run_folder(tmp_path, no_masks=False) == tmp_path / "run"
    assert demo.run_folder(tmp_path, no_masks=True) == tmp_path / "run_no_masks"
    import argparse

    cfg = demo._synth_config(argparse.Namespace(frames=None, size=None, movers=None, seed=None))
    s = SynthConfig()
    assert (cfg.frames, cfg.width, cfg.height, cfg.movers, cfg.seed) == (demo.DEMO_FRAMES, s.width, s.height, s.movers, s.seed)


@pytest.mark.slow
def test_demo_writes_where_out_says_and_no_masks_keeps_the_masked_run(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = ["demo", "--out", "d", "--frames", "8", "--size", "128x96", "--movers", "1", "--quiet"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "what the figures mean:" in out and "lower is better" in out
    masked = (tmp_path / "d" / "run" / "metrics.json").read_text()
    assert main([*args, "--no-masks"]) == 0
    out = capsys.readouterr().out
    assert "reusing synthetic sequence" in out and "run_no_masks" in out
    assert (tmp_path / "d" / "run" / "metrics.json").read_text() == masked  # the masked run is untouched
    assert (tmp_path / "d" / "run_no_masks" / "trajectory.txt").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]  # nothing written outside --out
