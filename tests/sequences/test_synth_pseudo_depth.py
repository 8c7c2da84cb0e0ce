"""The simulated teacher has the properties method.md says SC-DepthV3 relies on (and no more):
unknown scale and shift, not an affine function of depth, ordering kept between clearly different
depths, smooth surfaces, sharp object boundaries, normals roughly right."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
import torch

from depth.geometry import depth_to_normals
from sequences.synth import SynthConfig, build_world, simulate_pseudo_depth

# the exact model (surface ids, sharp boundaries); the network model: test_synth_teacher_network.py
CFG = SynthConfig(frames=60, width=160, height=120, movers=2, seed=2, pseudo_model="exact")


@pytest.fixture(scope="module")
def frames():
    world = build_world(CFG)
    renderer = world.renderer()
    rng = np.random.default_rng(11)
    out = []
    for i in range(0, CFG.frames, 10):
        f = renderer.render_frame(world.T_world_cam[i], [T[i] for T in world.T_world_movers])
        out.append((f, simulate_pseudo_depth(f.depth, f.surface, rng, CFG)))
    return world, out


def _affine_fit(d: np.ndarray, p: np.ndarray):
    A = np.stack([d.ravel(), np.ones(d.size)], 1)
    (a, b), *_ = np.linalg.lstsq(A, p.ravel(), rcond=None)
    resid = p.ravel() - A @ np.array([a, b])
    return a, b, np.sqrt(np.mean(resid**2)) / np.mean(np.abs(p))


def test_shape_dtype_positive_and_movers_included(frames):
    _, fs = frames
    for f, p in fs:
        assert p.shape == f.depth.shape and p.dtype == np.float32
        assert np.all(np.isfinite(p)) and p.min() > 0
    # movers are in the pseudo-depth: nearer than the static scene behind them
    f, p = next((f, p) for f, p in fs if f.mask.sum() > 100)
    ring = cv2.dilate(f.mask.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool) & ~f.mask
    assert np.median(p[f.mask]) < np.median(p[ring])


def test_scale_and_shift_are_unknown_and_it_is_not_affine(frames):
    _, fs = frames
    slopes = []
    for f, p in fs:
        a, b, rel_resid = _affine_fit(f.depth, p)
        slopes.append(a)
        assert rel_resid > 0.005  # not exactly an affine function of depth ...
        rank_corr = np.corrcoef(np.argsort(np.argsort(f.depth.ravel())), np.argsort(np.argsort(p.ravel())))[0, 1]
        assert rank_corr > 0.97  # ... but depth-like: larger = farther
    slopes = np.array(slopes)
    assert slopes.max() / slopes.min() > 1.5  # a different scale per frame
    assert np.all((slopes > 0.2) & (slopes < 4.0))


def test_ordering_of_clearly_different_depths_is_kept(frames):
    """The confident ranking loss uses pairs whose teacher ratio exceeds 1 + 0.15 (method.md)."""
    _, fs = frames
    rng = np.random.default_rng(0)
    kept, total = 0, 0
    for f, p in fs:
        d, pf = f.depth.ravel(), p.ravel()
        i, j = rng.integers(0, d.size, (2, 20000))
        clear = d[i] / d[j] > 1.15
        kept += int((pf[i][clear] > pf[j][clear]).sum())
        total += int(clear.sum())
    assert total > 10000
    assert kept / total >= 0.95, kept / total


def _interior(ids: np.ndarray, radius: int) -> np.ndarray:
    """Pixels whose (2r+1)^2 neighbourhood lies on one surface and inside the image."""
    k = 2 * radius + 1
    lo = cv2.erode(ids.astype(np.float32), np.ones((k, k), np.uint8))
    hi = cv2.dilate(ids.astype(np.float32), np.ones((k, k), np.uint8))
    inner = lo == hi
    inner[:radius], inner[-radius:], inner[:, :radius], inner[:, -radius:] = False, False, False, False
    return inner


def test_smooth_within_surfaces_but_noisy(frames):
    """The error (log pseudo-depth minus its best fit gamma * log depth + c) is there, and it is
    smooth: its Laplacian is small next to its size (white noise would make it ~4.5x its size)."""
    _, fs = frames
    for f, p in fs:
        inner = _interior(f.surface, 3)
        ld, lp = np.log(f.depth), np.log(p)
        A = np.stack([ld[inner], np.ones(inner.sum())], 1)
        coef, *_ = np.linalg.lstsq(A, lp[inner], rcond=None)
        resid = (lp - coef[0] * ld - coef[1]).astype(np.float32)
        lap = cv2.Laplacian(resid, cv2.CV_32F)[inner]
        size = np.std(resid[inner])
        assert size > 0.005, size
        assert np.std(lap) < 0.5 * size, (np.std(lap), size)


def test_sharp_at_object_boundaries(frames):
    """Across a depth edge between surfaces the pseudo-depth jumps as much as the depth does (scaled
    by its gamma) instead of being blurred into a ramp."""
    _, fs = frames
    ratios = []
    for f, p in fs:
        ld, lp = np.log(f.depth), np.log(p)
        # steps two pixels wide across a vertical edge, so any blur would show
        jump_d = ld[:, 4:] - ld[:, :-4]
        jump_p = lp[:, 4:] - lp[:, :-4]
        other = f.surface[:, 4:] != f.surface[:, :-4]
        big = other & (np.abs(jump_d) > 0.25)
        ratios.append(jump_p[big] / jump_d[big])
    r = np.concatenate(ratios)
    assert len(r) > 200
    lo, hi = CFG.pseudo_gamma_range
    assert np.median(r) > 0.8 * lo and np.quantile(r, 0.1) > 0.5 * lo
    assert np.median(r) < 1.25 * hi


def test_normals_roughly_agree_with_ground_truth(frames):
    world, fs = frames
    K = torch.tensor(world.K, dtype=torch.float64)
    for f, p in fs:
        n_gt = depth_to_normals(torch.tensor(f.depth, dtype=torch.float64)[None, None], K)[0]
        n_ps = depth_to_normals(torch.tensor(p, dtype=torch.float64)[None, None], K)[0]
        inner = torch.tensor(_interior(f.surface, 2))
        cos = (n_gt * n_ps).sum(0)[inner].clamp(-1, 1)
        angle = torch.rad2deg(torch.acos(cos))
        assert float(angle.median()) < 20.0, float(angle.median())


def test_deterministic_given_the_rng_and_depends_on_it(frames):
    _, fs = frames
    f, _ = fs[1]
    a = simulate_pseudo_depth(f.depth, f.surface, np.random.default_rng(3), CFG)
    b = simulate_pseudo_depth(f.depth, f.surface, np.random.default_rng(3), CFG)
    c = simulate_pseudo_depth(f.depth, f.surface, np.random.default_rng(4), CFG)
    assert a.tobytes() == b.tobytes()
    assert not np.allclose(a, c)


def test_parameters_take_effect(frames):
    world, fs = frames
    f, _ = fs[2]
    plain = dataclasses.replace(
        CFG, pseudo_scale_range=(1.0, 1.0), pseudo_shift_range=(0.0, 0.0), pseudo_gamma_range=(1.0, 1.0),
        pseudo_distortion=0.0, pseudo_noise=0.0, pseudo_noise_after=0.0,
    )
    p = simulate_pseudo_depth(f.depth, f.surface, np.random.default_rng(0), plain)
    # no distortion, noise, scale or shift: what is left is the smoothing of inverse depth within
    # surfaces, exact inside a plane (inverse depth is affine in the image there). Faces: a surface
    # (a box) has several, told apart by their normals.
    n = depth_to_normals(torch.tensor(f.depth, dtype=torch.float64)[None, None], torch.tensor(world.K))[0].numpy()
    faces = f.surface * 1000 + np.rint(n[0] * 4 + 4) * 100 + np.rint(n[1] * 4 + 4) * 10 + np.rint(n[2] * 4 + 4)
    inner = _interior(faces, int(np.ceil(3 * CFG.pseudo_smooth_px)))
    assert inner.mean() > 0.3
    np.testing.assert_allclose(p[inner], f.depth[inner], rtol=1e-4)
    # each error term, switched on alone, makes a difference
    for field, value in (("pseudo_distortion", 0.04), ("pseudo_noise", 0.01), ("pseudo_gamma_range", (1.1, 1.1))):
        q = simulate_pseudo_depth(f.depth, f.surface, np.random.default_rng(0), dataclasses.replace(plain, **{field: value}))
        assert np.abs(np.log(q[inner] / p[inner])).mean() > 0.002, field


def test_invalid_depth_is_filled_far_and_all_invalid_is_an_error(frames):
    _, fs = frames
    f, _ = fs[0]
    depth = f.depth.copy()
    depth[:10, :10] = 0
    p = simulate_pseudo_depth(depth, f.surface, np.random.default_rng(0), CFG)
    assert np.all(np.isfinite(p)) and np.median(p[:10, :10]) > np.quantile(p, 0.9)
    with pytest.raises(ValueError, match="no valid pixel"):
        simulate_pseudo_depth(np.zeros_like(depth), f.surface, np.random.default_rng(0), CFG)
