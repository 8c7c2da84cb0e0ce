"""The depth exponent: unit-baseline inverse depths, the exponent recovered from compressed depth,
the linearisation, and the tracker learning it on rendered views (asymmetric K)."""

import numpy as np
import pytest

from vo.config import VOConfig
from vo.mono.config import CalibrationConfig
from vo.mono.depth_calibration import DepthExponent, exponent_costs, inverse_depth_unit_baseline
from vo.mono.tracker import FlowTracker


def _project(X, K):
    return np.stack([K[0, 0] * X[:, 0] / X[:, 2] + K[0, 2], K[1, 1] * X[:, 1] / X[:, 2] + K[1, 2]], 1)


def _two_views(sc, rng, n=600, z=(2.0, 40.0)):
    X = np.stack([rng.uniform(-8, 8, n), rng.uniform(-3, 3, n), np.exp(rng.uniform(*np.log(z), n))], 1)
    T = sc.pose((1.0, -2.0, 0.5), (0.3, -0.1, 0.9))  # T_cur_kf, |t| ~ 0.96
    Y = X @ T[:3, :3].T + T[:3, 3]
    return X, T, _project(X, sc.K), _project(Y, sc.K)


def test_inverse_depth_exact_and_at_infinity(sc):
    rng = np.random.default_rng(0)
    X, T, a, b = _two_views(sc, rng)
    t = T[:3, 3]
    rho = inverse_depth_unit_baseline(a, b, T[:3, :3], t, sc.K)
    # unit baseline: depth in units of |t|
    np.testing.assert_allclose(rho, np.linalg.norm(t) / X[:, 2], rtol=1e-6)
    # a direction (a point at infinity) seen in both views: inverse depth 0, not inf or nan
    d = np.array([[0.2, -0.1, 1.0]])
    rho_inf = inverse_depth_unit_baseline(_project(d, sc.K), _project(d @ T[:3, :3].T, sc.K), T[:3, :3], t, sc.K)
    assert abs(rho_inf[0]) < 1e-9


@pytest.mark.parametrize("p_true", [1.0, 4.0])
def test_exponent_recovered_from_compressed_depth(sc, p_true):
    """Network depth d = 0.2 * z ** (1 / p) (compressed for p > 1, 1 % noise), parallax noise
    0.3 px: the pooled estimate over 6 frames is p within 10 %."""
    est = DepthExponent(CalibrationConfig(exponent_range=(1.0, 10.0), min_frames=3))
    for seed in range(6):
        rng = np.random.default_rng(seed)
        X, T, a, b = _two_views(sc, rng)
        b = b + rng.normal(0, 0.3, b.shape)
        d = 0.2 * X[:, 2] ** (1.0 / p_true) * np.exp(rng.normal(0, 0.01, len(X)))
        est.update(d, inverse_depth_unit_baseline(a, b, T[:3, :3], T[:3, 3], sc.K))
    assert est.frames == 6
    assert est.exponent == pytest.approx(p_true, rel=0.1)


def test_exponent_costs_flat_without_translation_information():
    """Pure noise inverse depths (no parallax signal): the cost curve carries no preference."""
    rng = np.random.default_rng(1)
    d = rng.uniform(0.1, 0.3, 500)
    J = exponent_costs(d, rng.normal(0, 1e-3, 500), np.arange(1.0, 10.01, 0.25))
    assert (J.max() - J.min()) / J.min() < 0.05


def test_linearise_raw_round_trip_and_defaults():
    cfg = CalibrationConfig()
    est = DepthExponent(cfg)
    assert est.exponent == 1.0  # nothing measured yet
    d = np.array([[0.18, 0.2, 0.0], [0.22, 0.21, np.nan]], np.float32)
    out = est.linearise(d, 1.0)
    assert est.reference == pytest.approx(0.205, abs=1e-6)  # the first keyframe's median
    np.testing.assert_array_equal(out[:, :2], d[:, :2])
    lin = est.linearise(d, 4.0)
    assert lin[0, 2] == 0 and lin[1, 2] == 0  # no depth stays no depth
    np.testing.assert_allclose(lin[0, 0], 0.205 * (0.18 / 0.205) ** 4, rtol=1e-5)
    np.testing.assert_allclose(est.raw(lin[:, :2], 4.0), d[:, :2], rtol=1e-5)
    fixed = DepthExponent(CalibrationConfig(fixed_exponent=3.0))
    assert fixed.exponent == 3.0 and not fixed.estimating
    fixed.update(np.full(100, 0.2), np.full(100, 0.1))  # nothing is measured with a fixed exponent
    assert fixed.frames == 0 and not fixed.total.any()
    assert DepthExponent(CalibrationConfig(enabled=False, fixed_exponent=3.0)).exponent == 1.0
    with pytest.raises(ValueError):
        CalibrationConfig(exponent_range=(2.0, 10.0))
    with pytest.raises(ValueError):
        CalibrationConfig(fixed_exponent=-1.0)


def test_tracker_learns_the_exponent_and_linearises_the_next_keyframe(sc, scene):
    """Keyframe depth compressed as z ** (1/3) (the room spans 1-6 m): after essential-matrix
    frames the tracker's estimate is ~3, and the next keyframe's depth comes back proportional to
    true depth (log-log slope 1)."""
    cfg = VOConfig()
    cfg.mono.calibration.min_frames = 3
    tr = FlowTracker(cfg)
    kf = scene.render(np.eye(4))
    compress = lambda z: np.where(z > 0, 0.5 * np.maximum(z, 1e-6) ** (1 / 3), 0).astype(np.float32)  # noqa: E731
    d0, c_edge = tr.keyframe_depth(kf.image, compress(kf.depth))  # the first keyframe: exponent 1
    assert c_edge == 1.0 and np.allclose(d0, compress(kf.depth))
    tr.set_keyframe(kf.image, d0, sc.K, float(np.median(d0[d0 > 0])))
    T = np.eye(4)
    models = []
    for _ in range(5):
        T = T @ sc.pose((0.3, -0.4, 0.1), (0.04, -0.01, 0.03))
        out = tr.track(scene.render(T).image)
        models.append(out.model)
    assert models.count("essential") >= 3, models
    p = tr.calibration.exponent
    assert p == pytest.approx(3.0, rel=0.15)
    nxt = scene.render(T)
    lin, _ = tr.keyframe_depth(nxt.image, compress(nxt.depth))
    ok = nxt.depth > 0.5
    slope = np.polyfit(np.log(nxt.depth[ok]), np.log(lin[ok]), 1)[0]
    assert slope == pytest.approx(1.0, abs=0.15)
    tr.set_keyframe(nxt.image, lin, sc.K, float(np.median(lin[lin > 0])))
    assert tr.kf_exponent == pytest.approx(p)
    assert tr.track(scene.render(T @ sc.pose((0.2, 0.1, 0.0), (0.03, 0.0, 0.02))).image).record()["depth_exponent"] == pytest.approx(p, abs=1e-3)
