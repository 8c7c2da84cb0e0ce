"""The trainer's CPU speed options change how, not what, it computes: channels-last layout gives the
same losses as NCHW, bf16 autocast stays close to float32 (the long-run check is
benches/check_bf16_curve.py)."""

from __future__ import annotations

import pytest
import torch

from training.config import resolve_config
from training.trainer import Trainer


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory):
    from sequences.synth import SynthConfig, generate_sequence

    out = tmp_path_factory.mktemp("synth_speed") / "seq"
    generate_sequence(out, SynthConfig(frames=8, width=96, height=80, movers=1, seed=5), progress=False)
    return out


def _history(seq, out, cache, **over):
    cfg = resolve_config(overrides={
        "out_dir": str(out), "data.sequences": [str(seq)], "size": (64, 64), "data.cache_dir": str(cache),
        "data.pseudo_depth.teacher": "synthetic", "data.pseudo_depth.compute_missing": True, "data.num_workers": 0,
        "data.val_split": "none", "data.static_filter.measure": "none", "optim.batch_size": 2, "optim.iterations": 3,
        "optim.checkpoint_every": 100, "optim.val_every": 0, "optim.device": "cpu", "log.progress": False,
        "loss.ern_num_anchors": 300, **over,
    })
    trainer = Trainer(cfg)
    conv = trainer.depth_net.encoder.conv1.weight
    layout_cl = conv.is_contiguous(memory_format=torch.channels_last) and not conv.is_contiguous()
    return trainer.fit().history, layout_cl


def test_channels_last_trains_the_same_as_nchw(synth_dir, tmp_path):
    cl, is_cl = _history(synth_dir, tmp_path / "cl", tmp_path / "cache", **{"optim.channels_last": True})
    plain, is_plain_cl = _history(synth_dir, tmp_path / "plain", tmp_path / "cache", **{"optim.channels_last": False})
    assert is_cl and not is_plain_cl
    # the first step sees the same weights: equal to float rounding; Adam then turns rounding-level
    # gradient differences into steps of up to lr, so later steps agree less tightly
    for i, (a, b) in enumerate(zip(cl, plain)):
        for k in ("total", "photo", "geometry", "normal", "ranking", "relative_normal"):
            assert a[k] == pytest.approx(b[k], rel=1e-4 if i == 0 else 2e-2, abs=1e-6), (i, k)


def test_bf16_autocast_stays_close_to_float32(synth_dir, tmp_path):
    fp32, _ = _history(synth_dir, tmp_path / "fp32", tmp_path / "cache", **{"optim.iterations": 2})
    bf16, _ = _history(synth_dir, tmp_path / "bf16", tmp_path / "cache",
                       **{"optim.iterations": 2, "optim.cpu_precision": "bfloat16"})
    for a, b in zip(fp32, bf16):
        assert a["total"] == pytest.approx(b["total"], rel=0.05)
        assert a["total"] != b["total"]  # it did run in bf16


def test_cpu_precision_is_checked():
    with pytest.raises(ValueError, match="cpu_precision"):
        resolve_config(overrides={"optim.cpu_precision": "float16"})
