"""Adaptation to one sequence: the time budget stops training (and counts across resumes), the
warm start's weights are where training starts, the inference model is written, V3 with a teacher,
refusals (other settings / another sequence in OUT) and no empty folder after a failed start."""

from __future__ import annotations

import pytest
import torch

from depth.checkpoint import load_checkpoint, save_checkpoint
from depth.config import ModelConfig
from depth.depth_net import DepthNet
from depth.pose_net import PoseNet
from training.adapt import AdaptConfig, adapt, train_config
from training.metrics_log import read_metrics

FAST = {"data.static_filter.measure": "none", "loss.ern_num_anchors": 300}


def tiny(**kw) -> AdaptConfig:
    base = dict(minutes=0.05, warm_start="none", size=(64, 64), batch_size=2, threads=1, workers=0, device="cpu",
                checkpoint_every=1000, train_set=dict(FAST))
    base.update(kw)
    return AdaptConfig(**base)


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory):
    from sequences.synth import SynthConfig, generate_sequence

    out = tmp_path_factory.mktemp("synth_adapt") / "seq"
    generate_sequence(out, SynthConfig(frames=10, width=96, height=80, movers=1, seed=5), progress=False)
    return out


@pytest.fixture(scope="module")
def adapted(synth_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("adapt") / "run"
    return out, adapt(synth_dir, out, tiny(), progress=False)


def test_budget_stops_training_and_the_model_is_written(adapted, synth_dir):
    out, r = adapted
    assert not r.resumed and not r.reused and r.mode == "v1" and r.warm_start == ""
    assert r.iterations >= 1 and r.train_s >= 3.0  # 0.05 min
    rows = [row for row in read_metrics(out / "metrics.csv") if row["split"] == "train"]
    # the step that crossed the budget is the last: without it, training time was under 3 s
    assert rows[-1]["iteration"] == r.iterations
    last = load_checkpoint(out / "last.ckpt", build=False)
    assert last.extra["iteration"] == r.iterations and last.extra["elapsed_s"] == pytest.approx(r.train_s)
    model = load_checkpoint(r.model_path)  # weights only, float16, loadable as any checkpoint
    assert model.extra is None and model.metadata["weights_encoding"] == "float16"
    assert model.metadata["adapted_to"] == str(synth_dir) and model.metadata["iteration"] == r.iterations
    assert model.model_config.width == 64
    assert r.model_path.stat().st_size < 0.6 * (out / "last.ckpt").stat().st_size
    cfg = model.training_config
    assert cfg["data"]["load_depth_gt"] is False and cfg["data"]["load_masks"] is False  # no ground truth read


def test_rerun_reuses_then_a_larger_budget_trains_on(adapted, synth_dir):
    out, first = adapted
    again = adapt(synth_dir, out, tiny(), progress=False)
    assert again.reused and again.iterations == first.iterations
    more = adapt(synth_dir, out, tiny(minutes=0.1), progress=False)
    assert more.resumed and not more.reused
    assert more.iterations > first.iterations and more.train_s >= 6.0


def test_refuses_other_settings_or_another_sequence(adapted, synth_dir, tmp_path):
    out, _ = adapted
    with pytest.raises(ValueError, match=r"other settings \(lr differ"):
        adapt(synth_dir, out, tiny(lr=1e-3), progress=False)
    with pytest.raises(ValueError, match="holds an adaptation to .*not .*other"):
        adapt(tmp_path / "other", out, tiny(), progress=False)


def test_training_starts_from_the_warm_start(synth_dir, tmp_path):
    torch.manual_seed(3)
    cfg = ModelConfig(width=96, height=64)  # another size than the adaptation's: fully convolutional nets
    warm = save_checkpoint(tmp_path / "warm.ckpt", DepthNet(cfg), PoseNet(cfg))
    r = adapt(synth_dir, tmp_path / "run", tiny(warm_start=str(warm), lr=1e-12), progress=False)
    assert r.warm_start == str(warm)
    a = load_checkpoint(warm, build=False).depth_state_dict
    b = load_checkpoint(tmp_path / "run" / "last.ckpt", build=False).depth_state_dict
    weights = [k for k in a if k.endswith(".weight") and a[k].dim() == 4]
    # Adam moves each weight by about lr per step: still the warm start's weights
    assert weights and all(torch.allclose(a[k], b[k], rtol=0, atol=1e-9) for k in weights)
    assert any(not torch.equal(a[k], b[k]) for k in weights)  # ... and it did train


def test_v3_when_a_teacher_is_given(synth_dir, tmp_path):
    cfg = tiny(teacher="synthetic")
    assert cfg.resolved_mode == "v3"
    r = adapt(synth_dir, tmp_path / "run", cfg, progress=False)
    assert r.mode == "v3"
    assert all(r.history[-1][t] > 0 for t in ("photo", "geometry", "normal", "ranking"))


def test_config_errors_and_no_empty_folder(synth_dir, tmp_path):
    with pytest.raises(ValueError, match="v3 needs a teacher"):
        AdaptConfig(mode="v3")
    with pytest.raises(ValueError, match="minutes must be > 0"):
        AdaptConfig(minutes=0)
    with pytest.raises(ValueError, match="warm-start checkpoint not found"):
        train_config(str(synth_dir), tmp_path / "x", tiny(warm_start=str(tmp_path / "nope.ckpt")))
    out = tmp_path / "fails"
    with pytest.raises(ValueError):  # more snippets per batch than the sequence has
        adapt(synth_dir, out, tiny(batch_size=64), progress=False)
    assert not out.exists()


def test_run_adaptation_trains_at_the_size_the_run_was_given(synth_dir, tmp_path):
    """`scvo run --size WxH` without a checkpoint: the model is adapted at WxH (not the warm
    start's size), and the VO runs there."""
    from scvo.workflows import adapt_for_run
    from vo import VOConfig

    cfg = VOConfig(depth="net", size=(96, 64))
    out_cfg, r = adapt_for_run(synth_dir, tmp_path / "run", cfg, size_given=True, progress=False,
                               adapt_cfg=tiny(size=None), log=lambda *a: None)
    assert load_checkpoint(r.model_path, build=False).model_config.width == 96
    assert tuple(out_cfg.size) == (96, 64)


@pytest.mark.parametrize("native, size", [((1241, 376), (320, 96)), ((854, 480), (224, 128)), ((640, 480), (160, 128)),
                                          ((480, 640), (128, 160))])
def test_default_size_keeps_the_sequence_aspect(native, size):
    from training.adapt import aspect_matched_size

    assert aspect_matched_size(native, 160 * 128) == size
    with pytest.raises(ValueError):
        aspect_matched_size((0, 10), 100)


def test_warm_started_adaptation_trains_at_the_sequence_aspect(synth_dir, tmp_path):
    """No size given: the warm start's pixel count (a 2:1 warm start, 128x64) at the sequence's 6:5
    aspect (the synthetic frames are 96x80), not the warm start's own size."""
    cfg = ModelConfig(width=128, height=64)
    warm = save_checkpoint(tmp_path / "warm.ckpt", DepthNet(cfg), PoseNet(cfg))
    tcfg = train_config(str(synth_dir), tmp_path / "run", tiny(warm_start=str(warm), size=None))
    assert (tcfg.data.width, tcfg.data.height) == (128, 96)  # 12288 px at 4:3, nearest to 8192 px at 6:5


def test_frame_skip_from_the_motion_unless_given(adapted, synth_dir, tmp_path):
    """frame_skip 0: k chosen from the video's own frames (recorded in the result and the model's
    training config), capped so half the frames stay targets; a given k (default 1) is kept."""
    from training.adapt import auto_frame_skip

    out, r = adapted
    assert r.frame_skip == 1
    k, motion_px = auto_frame_skip(str(synth_dir), tiny(), (64, 64))
    assert motion_px > 0 and 1 <= k <= 2  # 10 frames: t - k .. t + k leaves half as targets for k <= 2
    assert train_config(str(synth_dir), tmp_path / "x", tiny(frame_skip=0)).data.frame_skip == k
    assert train_config(str(synth_dir), tmp_path / "x", tiny(frame_skip=2)).data.frame_skip == 2
    r0 = adapt(synth_dir, tmp_path / "auto", tiny(frame_skip=0, minutes=0.01), progress=False)
    assert r0.frame_skip == k
    assert load_checkpoint(r0.model_path, build=False).training_config["data"]["frame_skip"] == k
    with pytest.raises(ValueError, match="frame_skip >= 0"):
        AdaptConfig(frame_skip=-1)
