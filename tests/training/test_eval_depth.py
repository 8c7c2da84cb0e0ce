"""Depth metrics (hand-computed values, a literal re-implementation of SC-DepthV3's eval_depth.py),
the static/dynamic split, and evaluate_depth end to end on a synthetic sequence with movers."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from training.depth_metrics import (
    METRIC_KEYS,
    DepthMetricsAccumulator,
    abs_rel_map,
    depth_errors,
    evaluate_depth_image,
)
from training.eval_depth import depth_cap_for, evaluate_depth, format_table, save_figure, select_frames


# --- a literal copy of the formulas of SC-DepthV3's eval_depth.py (sc_depth_pl), the reference ----------

def _ref_compute_depth_errors(gt, pred):
    thresh = np.maximum((gt / pred), (pred / gt))
    a1 = (thresh < 1.25).mean()
    a2 = (thresh < 1.25 ** 2).mean()
    a3 = (thresh < 1.25 ** 3).mean()
    rmse = (gt - pred) ** 2
    rmse = np.sqrt(rmse.mean())
    rmse_log = (np.log(gt) - np.log(pred)) ** 2
    rmse_log = np.sqrt(rmse_log.mean())
    abs_rel = np.mean(np.abs(gt - pred) / gt)
    sq_rel = np.mean(((gt - pred) ** 2) / gt)
    return abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3


def _ref_evaluate(gt_depths, pred_depths, dynamic_masks=None, min_depth=0.1, max_depth=10.0):
    full_errors, static_errors, dynamic_errors = [], [], []
    for i in range(len(pred_depths)):
        gt_depth = gt_depths[i]
        gt_height, gt_width = gt_depth.shape[:2]
        mask = np.logical_and(gt_depth > min_depth, gt_depth < max_depth)
        pred_depth = cv2.resize(pred_depths[i], (gt_width, gt_height))
        val_pred_depth = pred_depth[mask]
        val_gt_depth = gt_depth[mask]
        ratio = np.median(val_gt_depth) / np.median(val_pred_depth)
        val_pred_depth *= ratio
        val_pred_depth[val_pred_depth < min_depth] = min_depth
        val_pred_depth[val_pred_depth > max_depth] = max_depth
        full_errors.append(_ref_compute_depth_errors(val_gt_depth, val_pred_depth))
        if dynamic_masks is not None:
            val_dynamic_mask = dynamic_masks[i][mask]
            static_errors.append(_ref_compute_depth_errors(val_gt_depth[val_dynamic_mask == 0],
                                                           val_pred_depth[val_dynamic_mask == 0]))
            if (val_gt_depth[val_dynamic_mask == 1]).shape[0] > 0:
                dynamic_errors.append(_ref_compute_depth_errors(val_gt_depth[val_dynamic_mask == 1],
                                                                val_pred_depth[val_dynamic_mask == 1]))
    out = {"full": np.array(full_errors).mean(0)}
    if dynamic_masks is not None:
        out["static"] = np.array(static_errors).mean(0)
        out["dynamic"] = np.array(dynamic_errors).mean(0)
    return out


# --- metric functions ---------------------------------------------------------------------------------

def test_depth_errors_hand_computed():
    gt = np.array([1.0, 2.0, 4.0, 8.0])
    pred = np.array([1.0, 2.5, 3.0, 16.0])
    m = depth_errors(gt, pred)
    # |d|/gt: 0, 0.25, 0.25, 1 ; d^2/gt: 0, 0.125, 0.25, 8 ; d^2: 0, 0.25, 1, 64
    assert m["abs_rel"] == pytest.approx(1.5 / 4)
    assert m["sq_rel"] == pytest.approx(8.375 / 4)
    assert m["rms"] == pytest.approx(np.sqrt(65.25 / 4))
    logs = np.log([1, 2.5 / 2, 4 / 3, 2.0]) ** 2
    assert m["rms_log"] == pytest.approx(np.sqrt(logs.mean()))
    # ratios max(gt/pred, pred/gt): 1, 1.25, 1.333, 2 -> < 1.25: 1 of 4 (1.25 is not < 1.25)
    assert m["a1"] == pytest.approx(0.25)
    assert m["a2"] == pytest.approx(0.75)  # 1.5625 > 1.333
    assert m["a3"] == pytest.approx(0.75)  # 1.953 < 2
    assert set(m) == set(METRIC_KEYS)


def test_depth_errors_rejects_bad_input():
    with pytest.raises(ValueError, match="no pixels"):
        depth_errors(np.zeros(0), np.zeros(0))
    with pytest.raises(ValueError, match="positive"):
        depth_errors(np.array([1.0, 0.0]), np.array([1.0, 1.0]))
    with pytest.raises(ValueError, match="matching"):
        depth_errors(np.ones(3), np.ones(4))


def test_median_scaling_makes_a_scaled_prediction_exact():
    rng = np.random.default_rng(0)
    gt = rng.uniform(0.5, 6.0, (30, 40))
    gt[rng.random(gt.shape) < 0.2] = 0.0  # invalid
    e = evaluate_depth_image(gt * 3.7 + (gt == 0) * 1.0, gt, max_depth=10.0)
    assert e.scale == pytest.approx(1 / 3.7)
    assert e.full["abs_rel"] == pytest.approx(0.0, abs=1e-12)
    assert e.full["a1"] == 1.0
    assert e.valid_pixels == int((gt > 0.1).sum())


def test_cap_and_min_depth_follow_the_reference_open_interval():
    gt = np.array([[0.05, 0.1, 0.5, 2.0, 10.0, 12.0]])
    pred = np.array([[1.0, 1.0, 0.5, 2.0, 1.0, 1.0]])
    e = evaluate_depth_image(pred, gt, max_depth=10.0)
    assert e.valid_pixels == 2  # 0.1 and 10.0 are outside (min, max) like the reference
    assert e.full["abs_rel"] == pytest.approx(0.0)


def test_matches_literal_sc_depth_eval_on_random_images():
    rng = np.random.default_rng(1)
    gts, preds, masks = [], [], []
    for i in range(5):
        gt = rng.uniform(0.3, 12.0, (24, 32)).astype(np.float32)
        gt[rng.random(gt.shape) < 0.15] = 0.0
        pred = (gt * rng.uniform(0.5, 2.0) * rng.lognormal(0, 0.3, gt.shape)).astype(np.float32) + 0.05
        mask = np.zeros(gt.shape, np.uint8)
        if i != 2:  # image 2 has no dynamic region: it must not enter the dynamic mean
            mask[5:15, 8 + i : 20 + i] = 1
        gts.append(gt), preds.append(pred), masks.append(mask)
    ref = _ref_evaluate(gts, [p.copy() for p in preds], masks)
    acc = DepthMetricsAccumulator()
    for gt, pred, mask in zip(gts, preds, masks):
        acc.add(evaluate_depth_image(pred, gt, max_depth=10.0, dynamic_mask=mask.astype(bool)), has_mask=True)
    s = acc.summary()
    for region, got in (("full", s), ("static", s["static"]), ("dynamic", s["dynamic"])):
        np.testing.assert_allclose([got[k] for k in METRIC_KEYS], ref[region], rtol=1e-6, atol=1e-9, err_msg=region)
    assert s["num_images"] == 5 and s["static"]["num_images"] == 5 and s["dynamic"]["num_images"] == 4


def test_split_uses_the_image_wide_scale_on_a_known_dynamic_region():
    gt = 1.0 + np.arange(400.0).reshape(20, 20) / 100  # 1 .. 4.99 m, distinct values
    dynamic = np.zeros(gt.shape, bool)
    dynamic[0:4, 0:4] = True  # 16 of 400 pixels, all nearer than the median (1.5x stays below it)
    pred = gt * 5.0
    pred[dynamic] *= 1.5  # the mover is predicted 50 % too far
    e = evaluate_depth_image(pred, gt, max_depth=10.0, dynamic_mask=dynamic)
    assert e.scale == pytest.approx(0.2)  # the medians come from the whole image, movers included
    assert e.static["abs_rel"] == pytest.approx(0.0)
    assert e.dynamic["abs_rel"] == pytest.approx(0.5)
    assert e.dynamic["a1"] == 0.0 and e.static["a1"] == 1.0
    assert e.full["abs_rel"] == pytest.approx(0.5 * 16 / 400)
    assert e.full["a1"] == pytest.approx(1 - 16 / 400)
    assert e.dynamic_pixels == 16
    err = abs_rel_map(pred, gt, max_depth=10.0)
    assert np.nanmax(err) == pytest.approx(0.5) and np.isclose(err[dynamic], 0.5).all()


def test_image_without_valid_gt_is_skipped_and_counted():
    acc = DepthMetricsAccumulator()
    acc.add(evaluate_depth_image(np.ones((4, 4)), np.zeros((4, 4)), max_depth=10.0))
    assert acc.skipped == 1 and len(acc) == 0
    with pytest.raises(ValueError, match="no image"):
        acc.summary()


def test_select_frames():
    assert select_frames(10, None).tolist() == list(range(10))
    assert select_frames(10, "2:8:3").tolist() == [2, 5]
    assert select_frames(10, "-2:").tolist() == [8, 9]
    assert select_frames(10, "1,4,9").tolist() == [1, 4, 9]
    with pytest.raises(ValueError, match="out of range"):
        select_frames(10, "3,10")
    with pytest.raises(ValueError, match="selects no frame"):
        select_frames(10, "5:5")
    with pytest.raises(ValueError, match="expected"):
        select_frames(10, "a-b")


# --- evaluate_depth on a synthetic sequence with movers --------------------------------------------------

class _Oracle:
    """Returns the sequence's own GT depth times ``scale``, and ``mover_factor`` times that on movers."""

    batch_size = 3

    def __init__(self, seq, frames, scale=2.0, mover_factor=1.0):
        self.frames = [seq[int(i)] for i in frames]
        self.k, self.scale, self.mover_factor = 0, scale, mover_factor

    def predict(self, images, out_size=None):
        from types import SimpleNamespace

        out = []
        for _ in range(len(images)):
            f = self.frames[self.k]
            self.k += 1
            d = np.where(f.depth > 0, f.depth, 1.0) * self.scale
            d = np.where(f.mask, d * self.mover_factor, d)
            assert out_size == (d.shape[1], d.shape[0])
            out.append(d.astype(np.float32))
        return SimpleNamespace(depth=np.stack(out))


@pytest.fixture(scope="module")
def synth_seq(tmp_path_factory):
    from sequences import open_sequence
    from sequences.synth import SynthConfig, generate_sequence

    out = tmp_path_factory.mktemp("synth_eval") / "seq"
    generate_sequence(out, SynthConfig(frames=8, width=96, height=72, movers=2, seed=5), progress=False)
    return open_sequence(out)


def test_evaluate_depth_oracle_and_mover_error(synth_seq, tmp_path):
    frames = select_frames(len(synth_seq), None)
    with_movers = [i for i in frames if (synth_seq[int(i)].mask & (synth_seq[int(i)].depth > 0.1)).any()]
    assert with_movers, "the synthetic sequence should show its movers"
    exact = evaluate_depth(_Oracle(synth_seq, frames), synth_seq, progress=False)
    assert exact.metrics["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert exact.metrics["a1"] == 1.0
    assert exact.metrics["dynamic"]["num_images"] == len(with_movers)

    res = evaluate_depth(_Oracle(synth_seq, frames, mover_factor=1.2), synth_seq, progress=False, figure_frames=2)
    # movers cover far less than half of each image, so the median and thus the scale stay exact
    assert res.metrics["static"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    assert res.metrics["dynamic"]["abs_rel"] == pytest.approx(0.2, rel=1e-5)
    assert 0 < res.metrics["abs_rel"] < 0.2
    assert res.max_depth == 10.0 and "indoor" in res.max_depth_source
    js = json.loads(json.dumps(res.to_json()))
    for key in METRIC_KEYS:
        assert key in js and key in js["dynamic"] and key in js["static"]
    table = format_table(res)
    assert "dynamic" in table and "abs_rel" in table
    png = save_figure(res, tmp_path / "fig.png")
    assert png.stat().st_size > 10_000 and len(res.samples) == 2


def test_evaluate_depth_with_a_network_and_errors(synth_seq):
    import torch

    from depth import DepthNet, ModelConfig

    torch.manual_seed(0)
    net = DepthNet(ModelConfig(width=64, height=64, num_layers=18)).eval()
    res = evaluate_depth(net, synth_seq, frames="0:4", progress=False)
    assert res.frames == 4 and 0 < res.metrics["abs_rel"] < 5
    with pytest.raises(ValueError, match="min_depth < max_depth"):
        evaluate_depth(net, synth_seq, max_depth=0.05, progress=False)


def test_depth_cap_rules(shared_data):
    from sequences import open_sequence

    kitti = open_sequence(shared_data / "kitti07_0-159")
    assert depth_cap_for(kitti)[0] == 80.0
    seven = open_sequence(shared_data / "7scenes_redkitchen_0-499")
    assert depth_cap_for(seven)[0] == 10.0
    with pytest.raises(ValueError, match="no ground-truth depth"):
        evaluate_depth(object(), kitti)
