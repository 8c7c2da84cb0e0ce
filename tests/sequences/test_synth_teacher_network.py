"""The synthetic teacher's ``network`` model (the default): errors as a monocular network makes them.
Boundaries are soft and their errors large next to flat regions (the ``exact`` model, a negative
control, stays sharp there), thin structures are flattened into their background with ordering
errors, and it is still depth-like (clearly different depths keep their order)."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
import torch

from depth.geometry import depth_to_normals
from sequences.synth import SynthConfig, build_world, simulate_pseudo_depth
from sequences.synth.sensor import depth_edges

CFG = SynthConfig(frames=60, width=160, height=120, movers=2, seed=2)
EXACT = dataclasses.replace(CFG, pseudo_model="exact")


@pytest.fixture(scope="module")
def frames():
    world = build_world(CFG)
    r = world.renderer()
    return world, [r.render_frame(world.T_world_cam[i], [T[i] for T in world.T_world_movers]) for i in range(0, 60, 10)]


def _local_error(f, p):
    """log pseudo-depth minus its best fit a log depth + c, less its own low frequencies (the drift)."""
    ld, lp = np.log(f.depth), np.log(p)
    A = np.stack([ld.ravel(), np.ones(ld.size)], 1)
    c = np.linalg.lstsq(A, lp.ravel(), rcond=None)[0]
    e = (lp - c[0] * ld - c[1]).astype(np.float32)
    return e - cv2.GaussianBlur(e, (0, 0), 6)


def _near_and_flat(f):
    edges = depth_edges(f.depth, 0.05).astype(np.uint8)
    near = cv2.dilate(edges, np.ones((3, 3), np.uint8)) > 0
    flat = ~(cv2.dilate(edges, np.ones((15, 15), np.uint8)) > 0)
    return near, flat


def test_errors_near_boundaries_are_larger_than_in_flat_regions(frames):
    _, fs = frames
    ratio = {}
    near_err = {}
    for name, cfg in (("network", CFG), ("exact", EXACT)):
        rng = np.random.default_rng(11)
        near_e, flat_e = [], []
        for f in fs:
            e = np.abs(_local_error(f, simulate_pseudo_depth(f.depth, f.surface, rng, cfg)))
            near, flat = _near_and_flat(f)
            near_e.append(e[near].mean())
            flat_e.append(e[flat].mean())
        ratio[name] = np.mean(near_e) / np.mean(flat_e)
        near_err[name] = np.mean(near_e)
    assert ratio["network"] > 5, ratio  # measured ~13
    assert ratio["exact"] < 3, ratio  # measured ~1.6: sharp, exact boundaries
    assert near_err["network"] > 5 * near_err["exact"], near_err


def test_boundaries_are_soft(frames):
    """Across a big depth edge the pseudo-depth step over 2 px is much smaller than the depth's."""
    _, fs = frames
    rng = np.random.default_rng(1)
    ratios = []
    for f in fs:
        p = simulate_pseudo_depth(f.depth, f.surface, rng, CFG)
        ld, lp = np.log(f.depth), np.log(p)
        jump_d, jump_p = ld[:, 2:] - ld[:, :-2], lp[:, 2:] - lp[:, :-2]
        big = (f.surface[:, 2:] != f.surface[:, :-2]) & (np.abs(jump_d) > 0.25)
        ratios.append(jump_p[big] / jump_d[big])
    r = np.concatenate(ratios)
    assert len(r) > 200 and np.median(r) < 0.6 * CFG.pseudo_gamma_range[0], np.median(r)


def _bar_scene():
    """Background at 4 m; a 3 px wide bar and a 30 px wide box, both at 2 m (surface ids 0, 1, 2)."""
    depth = np.full((60, 120), 4.0, np.float32)
    ids = np.zeros((60, 120), np.int32)
    depth[5:55, 30:33], ids[5:55, 30:33] = 2.0, 1
    depth[5:55, 70:100], ids[5:55, 70:100] = 2.0, 2
    return depth, ids


def test_thin_structures_are_flattened_with_ordering_errors():
    depth, ids = _bar_scene()
    bar, box = ids == 1, ids == 2
    bg = np.zeros_like(bar)
    bg[5:55, 40:60] = True
    rel = {"network": [], "exact": []}
    box_rel = []
    for seed in range(24):
        for name, cfg in (("network", CFG), ("exact", EXACT)):
            p = np.log(simulate_pseudo_depth(depth, ids, np.random.default_rng(seed), cfg))
            scale = np.median(p[bg]) - np.median(p[box])  # the teacher's own near/far contrast
            rel[name].append((np.median(p[bar]) - np.median(p[box])) / scale)  # 0 = as near as the box, 1 = background
            if name == "network":
                box_rel.append(scale)
    net, exact = np.array(rel["network"]), np.array(rel["exact"])
    assert np.all(np.array(box_rel) > 0)  # a wide object always stays in front of the background
    assert np.all(np.abs(exact) < 0.2)  # the exact model keeps the bar where it is
    assert np.median(net) > 0.5  # the network model flattens it towards the background ...
    assert np.any(net > 1.0)  # ... and past it for some parts: ordering errors on thin structures


def test_still_depth_like(frames):
    world, fs = frames
    rng = np.random.default_rng(11)
    pick = np.random.default_rng(0)
    kept, total = 0, 0
    K = torch.tensor(world.K, dtype=torch.float64)
    for f in fs:
        p = simulate_pseudo_depth(f.depth, f.surface, rng, CFG)
        assert p.dtype == np.float32 and np.isfinite(p).all() and p.min() > 0
        d, pf = f.depth.ravel(), p.ravel()
        i, j = pick.integers(0, d.size, (2, 20000))
        clear = d[i] / d[j] > 1.15  # the confident ranking loss's pairs (method.md)
        kept += int((pf[i][clear] > pf[j][clear]).sum())
        total += int(clear.sum())
        n_gt = depth_to_normals(torch.tensor(f.depth, dtype=torch.float64)[None, None], K)[0]
        n_ps = depth_to_normals(torch.tensor(p, dtype=torch.float64)[None, None], K)[0]
        _, flat = _near_and_flat(f)
        angle = torch.rad2deg(torch.acos((n_gt * n_ps).sum(0)[torch.tensor(flat)].clamp(-1, 1)))
        assert float(angle.median()) < 30.0  # normals rougher than the exact model's, still usable
    assert kept / total > 0.93, kept / total


def test_deterministic_given_the_rng(frames):
    _, fs = frames
    f = fs[2]
    a = simulate_pseudo_depth(f.depth, f.surface, np.random.default_rng(3), CFG)
    b = simulate_pseudo_depth(f.depth, f.surface, np.random.default_rng(3), CFG)
    c = simulate_pseudo_depth(f.depth, f.surface, np.random.default_rng(4), CFG)
    assert a.tobytes() == b.tobytes() and not np.allclose(a, c)
