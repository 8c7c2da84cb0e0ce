"""The synthetic depth sensor (sequences/synth/sensor.py): noise that follows its model and grows
with depth, disparity quantisation, projector shadows beside nearer objects, holes at depth edges and
on grazing surfaces; ``depth_model: exact`` reproduces the generator's output from before the model."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from sequences.synth import SynthConfig, build_world, generate_sequence
from sequences.synth.sensor import depth_edges, noise_std, projector_shadow, quantisation_step, simulate_sensor_depth

CFG = SynthConfig(frames=30, width=160, height=120, movers=2, seed=4)
K = np.array([[200.0, 0.0, 79.3], [0.0, 200.0, 60.6], [0.0, 0.0, 1.0]])
QUIET = dict(depth_baseline_m=0.0, depth_edge_dropout=0.0, depth_range_m=(0.0, 100.0))  # noise and quantisation only


def _cfg(**kw) -> SynthConfig:
    return dataclasses.replace(CFG, **kw)


def test_noise_on_a_plane_follows_the_model_and_grows_with_depth():
    cfg = _cfg(**QUIET)
    stds = []
    for z in (1.0, 2.0, 3.0, 4.5):
        depth = np.full((120, 160), z, np.float32)
        cos = np.ones_like(depth)
        out = simulate_sensor_depth(depth, cos, K, np.random.default_rng(7), cfg)
        assert (out > 0).all()
        err = out.astype(np.float64) - z
        expected = np.sqrt(noise_std(z, 1.0, cfg) ** 2 + quantisation_step(z, cfg) ** 2 / 12)
        assert abs(err.mean()) < 0.1 * expected + 1e-4  # unbiased
        assert err.std() == pytest.approx(expected, rel=0.1), z
        stds.append(err.std())
    assert np.all(np.diff(stds) > 0) and stds[-1] > 8 * stds[0]  # sigma ~ z^2: 1 m -> 4.5 m is ~10x


def test_depth_is_quantised_in_disparity():
    cfg = _cfg(depth_noise_base=0.0, depth_noise_quadratic=0.0, depth_noise_angle=0.0, **QUIET)
    depth = np.linspace(0.8, 6.0, 120 * 160, dtype=np.float32).reshape(120, 160)
    out = simulate_sensor_depth(depth, np.ones_like(depth), K, np.random.default_rng(0), cfg).astype(np.float64)
    steps = cfg.depth_disparity_fb / out / cfg.depth_disparity_step  # disparity in steps: integers
    np.testing.assert_allclose(steps, np.rint(steps), atol=1e-3)
    assert np.abs(out - depth).max() <= quantisation_step(depth.max(), cfg) / 2 + 1e-3  # the nearest step
    # the steps grow as z^2: few distinct values far away, many near
    near, far = out[depth < 1.5], out[depth > 5.0]
    assert len(np.unique(near)) > 5 * len(np.unique(far))


def test_projector_shadow_beside_a_nearer_object():
    fx, b, z_fg, z_bg = 200.0, 0.075, 1.5, 4.0
    depth = np.full((40, 160), z_bg, np.float32)
    depth[:, 70:100] = z_fg
    shadow = projector_shadow(depth, fx, b)
    width = fx * b * (1 / z_fg - 1 / z_bg)  # 6.25 px
    cols = np.flatnonzero(shadow.any(0))
    assert shadow[:, cols].all()  # whole columns (the object spans every row)
    assert cols.max() == 69 and abs(len(cols) - width) <= 1  # on the far side, left of the object
    assert not projector_shadow(depth, fx, -b)[:, :70].any()  # projector on the other side: the other side
    assert projector_shadow(depth, fx, -b)[:, 100:108].any()
    assert not projector_shadow(np.full((40, 160), 2.0, np.float32), fx, b).any()  # a plane: no shadow


def test_grazing_surfaces_and_range_are_holes():
    cfg = _cfg(depth_baseline_m=0.0, depth_edge_dropout=0.0)
    theta = np.linspace(0, 89.5, 160)
    cos = np.tile(np.cos(np.radians(theta)), (120, 1)).astype(np.float32)
    depth = np.full((120, 160), 2.0, np.float32)
    out = simulate_sensor_depth(depth, cos, K, np.random.default_rng(1), cfg)
    hole = out == 0
    assert hole[:, theta >= cfg.depth_max_incidence_deg].all()
    assert not hole[:, theta < cfg.depth_grazing_start_deg].any()
    ramp = hole[:, (theta > cfg.depth_grazing_start_deg) & (theta < cfg.depth_max_incidence_deg)].mean(0)
    assert 0 < ramp.mean() < 1 and ramp[-3:].mean() > ramp[:3].mean()  # more often towards grazing
    far = simulate_sensor_depth(np.full((8, 8), 9.0, np.float32), np.ones((8, 8), np.float32), K,
                                np.random.default_rng(1), cfg)
    assert (far == 0).all()  # beyond the working range


@pytest.fixture(scope="module")
def rendered():
    world = build_world(CFG)
    r = world.renderer()
    frames = [r.render_frame(world.T_world_cam[i], [T[i] for T in world.T_world_movers]) for i in (0, 10, 20, 29)]
    return world, frames


def test_rendered_frames_have_holes_at_depth_edges_and_noise_growing_with_depth(rendered):
    world, frames = rendered
    rng = np.random.default_rng(3)
    near_rate, flat_rate, errs, zs = [], [], [], []
    for f in frames:
        out = simulate_sensor_depth(f.depth, f.cos_incidence, world.K, rng, CFG)
        valid = f.depth > 0
        hole = valid & (out == 0)
        edges = depth_edges(f.depth, CFG.depth_edge_jump).astype(np.uint8)
        near = cv2.dilate(edges, np.ones((3, 3), np.uint8)) > 0
        flat = valid & ~(cv2.dilate(edges, np.ones((15, 15), np.uint8)) > 0) & (f.cos_incidence > 0.5)
        near_rate.append(hole[near].mean())
        flat_rate.append(hole[flat].mean())
        ok = flat & ~hole
        errs.append(out[ok] - f.depth[ok])
        zs.append(f.depth[ok])
    assert np.mean(near_rate) > 0.3 and np.mean(near_rate) > 20 * np.mean(flat_rate), (near_rate, flat_rate)
    err, z = np.concatenate(errs), np.concatenate(zs)
    bins = [(z >= a) & (z < b) for a, b in ((1.0, 2.0), (2.0, 3.0), (3.0, 4.5))]
    stds = [err[m].std() for m in bins if m.sum() > 500]
    assert len(stds) >= 2 and np.all(np.diff(stds) > 0), stds


# sums over a 4-frame 64x48 sequence written by the generator before the sensor and network models
# existed (commit 4965136): rgb, depth PNG values, valid depth pixels, mask, sum of log pseudo-depth
EXACT_BEFORE = (2729617, 197751821, 12288, 372810, 12206.656467366945)


def _written_sums(root):
    names = sorted(p.stem for p in (root / "rgb").iterdir())
    rgb = np.stack([cv2.imread(str(root / "rgb" / f"{n}.png")) for n in names]).astype(np.int64)
    depth = np.stack([cv2.imread(str(root / "depth" / f"{n}.png"), cv2.IMREAD_UNCHANGED) for n in names]).astype(np.int64)
    mask = np.stack([cv2.imread(str(root / "mask" / f"{n}.png"), cv2.IMREAD_UNCHANGED) for n in names]).astype(np.int64)
    pd = np.stack([np.load(root / "pseudo_depth" / f"{n}.npy") for n in names]).astype(np.float64)
    return int(rgb.sum()), int(depth.sum()), int((depth > 0).sum()), int(mask.sum()), float(np.log(pd).sum())


def test_exact_models_reproduce_the_previous_output_and_the_defaults_differ(tmp_path):
    small = SynthConfig(frames=4, width=64, height=48, movers=1, seed=5)
    exact = generate_sequence(tmp_path / "exact", dataclasses.replace(small, depth_model="exact", pseudo_model="exact"),
                              progress=False)
    got = _written_sums(exact)
    assert got[:4] == pytest.approx(EXACT_BEFORE[:4], rel=1e-6)
    assert got[4] == pytest.approx(EXACT_BEFORE[4], rel=1e-6)
    default = _written_sums(generate_sequence(tmp_path / "default", small, progress=False))
    assert default[0] == got[0] and default[3] == got[3]  # the same images and masks ...
    assert default[2] < got[2]  # ... the sensor's holes ...
    assert abs(default[4] - got[4]) > 1.0  # ... and another teacher


def test_sensor_is_deterministic_given_the_rng(rendered):
    world, frames = rendered
    f = frames[1]
    a = simulate_sensor_depth(f.depth, f.cos_incidence, world.K, np.random.default_rng(5), CFG)
    b = simulate_sensor_depth(f.depth, f.cos_incidence, world.K, np.random.default_rng(5), CFG)
    c = simulate_sensor_depth(f.depth, f.cos_incidence, world.K, np.random.default_rng(6), CFG)
    assert a.tobytes() == b.tobytes() and not np.array_equal(a, c)
    exact = simulate_sensor_depth(f.depth, f.cos_incidence, world.K, np.random.default_rng(5), _cfg(depth_model="exact"))
    assert np.array_equal(exact, f.depth)
