"""The training loop at tiny resolution: checkpoints and config, exact resume (with and without
workers), NaN/Inf handling, resume refusals, and the loss going down on real 7-Scenes frames."""

from __future__ import annotations

import math

import pytest
import torch

from depth.checkpoint import load_checkpoint
from scvo_base.config import config_to_dict, load_config
from training.config import TrainConfig, resolve_config
from training.metrics_log import read_metrics
from training.trainer import NonFiniteLossError, Trainer


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory):
    from sequences.synth import SynthConfig, generate_sequence

    out = tmp_path_factory.mktemp("synth_train") / "seq"
    generate_sequence(out, SynthConfig(frames=12, width=96, height=80, movers=2, seed=3), progress=False)
    return out


def tiny_cfg(out_dir, seq, cache, **overrides) -> TrainConfig:
    base = {
        "out_dir": str(out_dir),
        "data.sequences": [str(seq)],
        "size": (64, 64),
        "data.cache_dir": str(cache),
        "data.pseudo_depth.teacher": "synthetic",
        "data.pseudo_depth.compute_missing": True,
        "data.num_workers": 0,
        "data.val_split": "range",
        "data.val_fraction": 0.25,
        "data.static_filter.measure": "none",
        "optim.batch_size": 2,
        "optim.iterations": 4,
        "optim.val_every": 2,
        "optim.checkpoint_every": 2,
        "optim.log_every": 1,
        "optim.device": "cpu",
        "log.progress": False,
        "loss.ern_num_anchors": 500,
    }
    base.update(overrides)
    return resolve_config(overrides=base)


def _weights(path):
    ckpt = load_checkpoint(path, build=False)
    return {**{f"d.{k}": v for k, v in ckpt.depth_state_dict.items()}, **{f"p.{k}": v for k, v in ckpt.pose_state_dict.items()}}


def test_loop_writes_loadable_checkpoints_config_and_metrics(synth_dir, tmp_path):
    cfg = tiny_cfg(tmp_path / "run", synth_dir, tmp_path / "cache", **{"log.rerun": str(tmp_path / "run" / "train.rrd")})
    result = Trainer(cfg).fit()
    assert result.iterations == 4 and len(result.history) == 4
    assert all(math.isfinite(h["total"]) and h["total"] > 0 for h in result.history)
    # V3 trains every V3 term
    assert all(result.history[-1][t] > 0 for t in ("photo", "geometry", "normal", "ranking", "relative_normal"))

    run = tmp_path / "run"
    ckpt = load_checkpoint(run / "last.ckpt")  # builds both nets: `scvo run` / eval-depth can use it
    assert ckpt.extra["iteration"] == 4 and ckpt.model_config.width == 64
    assert ckpt.training_config == config_to_dict(cfg)
    assert config_to_dict(load_config(TrainConfig, run / "config.yaml")) == config_to_dict(cfg)
    x = torch.rand(1, 3, 64, 64)
    assert ckpt.depth_net(x).shape == (1, 1, 64, 64)

    assert len(result.validations) == 2
    val = result.validations[-1]
    assert 0 < val["val_abs_rel"] < 5 and "val_dynamic_abs_rel" in val  # synth frames have GT depth and masks
    best = load_checkpoint(run / "best.ckpt", build=False)
    assert best.extra["iteration"] == result.best_iteration
    assert result.best_value == min(v["val_abs_rel"] for v in result.validations)

    rows = read_metrics(run / "metrics.csv")
    train_rows = [r for r in rows if r["split"] == "train"]
    assert [r["iteration"] for r in train_rows] == [1, 2, 3, 4]
    assert train_rows[-1]["total"] == pytest.approx(result.history[-1]["total"], rel=1e-5)
    assert [r["iteration"] for r in rows if r["split"] == "val"] == [2, 4]
    assert (run / "train.rrd").stat().st_size > 1000


@pytest.mark.parametrize("workers", [0, 2])
def test_resume_continues_exactly(synth_dir, tmp_path, workers):
    # 7 train snippets, batch 2: 3 steps per epoch; stopping at 2 resumes mid-epoch, 4 crosses an epoch
    # validation (and best.ckpt) only without workers: the worker variant is about the data path
    over = {"data.num_workers": workers, "optim.iterations": 4, "optim.checkpoint_every": 2,
            "optim.val_every": 0 if workers else 2}
    full = Trainer(tiny_cfg(tmp_path / "full", synth_dir, tmp_path / "cache", **over)).fit()

    half = Trainer(tiny_cfg(tmp_path / "half", synth_dir, tmp_path / "cache", **{**over, "optim.iterations": 2})).fit()
    cfg = tiny_cfg(tmp_path / "half", synth_dir, tmp_path / "cache", **over)  # longer run: allowed change
    rest = Trainer(cfg, resume=True).fit()

    assert half.iterations == 2 and rest.history[0]["iteration"] == 3
    joined = half.history + rest.history
    assert [h["iteration"] for h in joined] == [h["iteration"] for h in full.history]
    for a, b in zip(full.history, joined):
        assert a == b  # bit-for-bit: every term, valid fraction and gradient norm
    wa, wb = _weights(tmp_path / "full" / "last.ckpt"), _weights(tmp_path / "half" / "last.ckpt")
    assert wa.keys() == wb.keys()
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert full.best_value == rest.best_value
    # the metrics log holds one history, not the stopped run's tail twice
    rows = [r["iteration"] for r in read_metrics(tmp_path / "half" / "metrics.csv") if r["split"] == "train"]
    assert rows == list(range(1, 5))


def test_nan_loss_stops_and_keeps_last_good_checkpoint(synth_dir, tmp_path, monkeypatch):
    import training.trainer as trainer_mod

    real = trainer_mod.compute_objective
    calls = {"n": 0}

    def poisoned(*args, **kwargs):
        out = real(*args, **kwargs)
        calls["n"] += 1
        if calls["n"] > 2 * 2:  # iteration 3 (two per-sample calls per step)
            out.terms["geometry"] = out.terms["geometry"] * float("nan")
            out.total = out.total + out.terms["geometry"]
        return out

    monkeypatch.setattr(trainer_mod, "compute_objective", poisoned)
    cfg = tiny_cfg(tmp_path / "run", synth_dir, tmp_path / "cache", **{"optim.val_every": 0})
    trainer = Trainer(cfg)
    with pytest.raises(NonFiniteLossError, match=r"iteration 3: non-finite loss term total, loss term geometry") as exc:
        trainer.fit()
    assert exc.value.iteration == 3
    assert "last.ckpt" in str(exc.value)
    ckpt = load_checkpoint(tmp_path / "run" / "last.ckpt", build=False)
    assert ckpt.extra["iteration"] == 2
    assert all(torch.isfinite(v).all() for v in ckpt.depth_state_dict.values() if v.is_floating_point())


def test_nan_gradient_stops(synth_dir, tmp_path, monkeypatch):
    import training.trainer as trainer_mod

    real = trainer_mod.compute_objective

    def nan_grad(tgt, refs, K, depth_tgt, *args, **kwargs):
        out = real(tgt, refs, K, depth_tgt, *args, **kwargs)
        out.total = out.total + torch.sqrt(depth_tgt[0].sum() * 0.0)  # value 0, gradient 0 * inf = NaN
        return out

    monkeypatch.setattr(trainer_mod, "compute_objective", nan_grad)
    cfg = tiny_cfg(tmp_path / "run", synth_dir, tmp_path / "cache", **{"optim.val_every": 0, "loss.mode": "v1"})
    with pytest.raises(NonFiniteLossError, match=r"iteration 1: non-finite gradients of depth_net"):
        Trainer(cfg).fit()
    assert not (tmp_path / "run" / "last.ckpt").exists()


def test_resume_refuses_changes_and_existing_runs(synth_dir, tmp_path):
    cfg = tiny_cfg(tmp_path / "run", synth_dir, tmp_path / "cache", **{"optim.iterations": 2, "optim.val_every": 0})
    Trainer(cfg).fit()
    with pytest.raises(ValueError, match="already holds a run"):
        Trainer(cfg)
    changed = tiny_cfg(tmp_path / "run", synth_dir, tmp_path / "cache",
                       **{"optim.iterations": 4, "optim.val_every": 0, "loss.mode": "v1", "optim.lr": 1e-3})
    with pytest.raises(ValueError, match=r"changes 2 key\(s\): loss.mode: 'v3' -> 'v1'; optim.lr"):
        Trainer(changed, resume=True)
    with pytest.raises(ValueError, match="nothing to resume"):
        Trainer(tiny_cfg(tmp_path / "other", synth_dir, tmp_path / "cache"), resume=True)


def test_config_checks():
    with pytest.raises(ValueError, match="model size 320x256 differs from data size 160x128"):
        resolve_config(overrides={"data.width": 160, "data.height": 128})
    with pytest.raises(ValueError, match="unknown config key 'optim.learning_rate'"):
        resolve_config(overrides={"optim.learning_rate": 1.0})
    with pytest.raises(ValueError, match="optim.lr must be > 0"):
        resolve_config(overrides={"optim.lr": 0})
    cfg = resolve_config(overrides={"size": (96, 64), "seed": 7})
    assert (cfg.model.width, cfg.model.height, cfg.data.width, cfg.data.height) == (96, 64, 96, 64)
    assert cfg.optim.seed == cfg.data.seed == 7
    assert cfg.needs_pseudo_depth and not resolve_config(overrides={"loss.mode": "v1"}).needs_pseudo_depth


def test_v1_loss_goes_down_on_real_7scenes(shared_data, tmp_path):
    """Adam steps on the same real snippets (no augmentation) must lower the V1 objective. Auto-mask
    is off so that the photometric mean runs over a fixed pixel set (with it, the kept set grows as
    the model improves and the mean is not comparable between steps)."""
    seq = shared_data / "7scenes_redkitchen_0-499"
    cfg = resolve_config(overrides={
        "out_dir": str(tmp_path / "run"),
        "data.sequences": [{"path": str(seq), "options": {"end": 12, "load_depth": False}}],
        "size": (64, 64), "data.cache_dir": str(tmp_path / "cache"), "data.frame_skip": 4,
        "data.num_workers": 0, "data.static_filter.measure": "none", "data.augment.enabled": False,
        "data.load_depth_gt": False, "loss.mode": "v1", "loss.use_automask": False,
        "optim.batch_size": 4, "optim.iterations": 12, "optim.val_every": 0,
        "optim.checkpoint_every": 100, "optim.device": "cpu", "log.progress": False,
    })
    result = Trainer(cfg).fit()  # 4 snippets (targets 4..7): every step sees the same batch
    h = [x["total"] for x in result.history]
    assert h[-1] < 0.7 * h[0], h
    assert max(h[-4:]) < min(h[:2]), h


def test_rng_state_roundtrip_and_per_sample_generators():
    import random

    import numpy as np

    from training.rng import capture_rng_state, restore_rng_state, sample_generator, val_generator

    state = capture_rng_state()
    a = (random.random(), np.random.rand(), torch.rand(3))
    restore_rng_state(state)
    b = (random.random(), np.random.rand(), torch.rand(3))
    assert a[0] == b[0] and a[1] == b[1] and torch.equal(a[2], b[2])
    draw = lambda g: torch.randint(0, 10**9, (4,), generator=g)  # noqa: E731
    assert torch.equal(draw(sample_generator(0, 1, 5)), draw(sample_generator(0, 1, 5)))
    others = [sample_generator(0, 2, 5), sample_generator(0, 1, 6), sample_generator(1, 1, 5), val_generator(0, 5)]
    assert all(not torch.equal(draw(sample_generator(0, 1, 5)), draw(g)) for g in others)
