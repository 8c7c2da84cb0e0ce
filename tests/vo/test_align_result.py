"""AlignResult and the uncertainty conversion to GTSAM's Pose3 convention (checked with GTSAM itself)."""

import gtsam
import numpy as np
import pytest

from vo.align.result import (
    AlignResult,
    adjoint_gtsam,
    failed_result,
    information_left_to_gtsam,
    invert_se3,
    pose_error,
    se3_retract,
)
from se3_helpers import se3 as _pose


T_MEAS = _pose([0.3, -0.5, 0.2], [0.4, -0.1, 0.25])


def _random_information(seed, order):
    """An SPD information whose covariance has translations ~mm and rotations ~mrad, correlated."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(6, 6))
    cov = A @ A.T + 6 * np.eye(6)
    scale = np.array([1e-3] * 3 + [2e-3] * 3) if order == "vw" else np.array([2e-3] * 3 + [1e-3] * 3)
    cov = cov * np.outer(scale, scale) / 10
    return np.linalg.inv(cov)


def test_adjoint_equals_gtsam():
    np.testing.assert_allclose(adjoint_gtsam(T_MEAS), gtsam.Pose3(T_MEAS).AdjointMap(), atol=1e-12)


@pytest.mark.parametrize("order", ["vw", "wv"])
def test_information_conversion_matches_gtsam_tangent_by_sampling(order):
    # Draw left perturbations eps ~ N(0, Lambda_left^-1), form T = exp(eps) T_meas, and express each
    # in GTSAM's own chart: xi = Logmap(T_meas^-1 T). Their covariance must be the inverse of the
    # converted information.
    info_left = _random_information(1, order)
    cov_left = np.linalg.inv(info_left)
    rng = np.random.default_rng(2)
    eps = rng.multivariate_normal(np.zeros(6), cov_left, size=20000)
    pose_meas = gtsam.Pose3(T_MEAS)
    xis = np.empty_like(eps)
    for i, e in enumerate(eps):
        v, w = (e[:3], e[3:]) if order == "vw" else (e[3:], e[:3])
        T = se3_retract(v, w) @ T_MEAS
        xis[i] = gtsam.Pose3.Logmap(pose_meas.between(gtsam.Pose3(T)))
    cov_xi = np.cov(xis.T)
    expected = np.linalg.inv(information_left_to_gtsam(info_left, T_MEAS, order))
    # 20000 samples: ~1 % sampling error on each (co)variance relative to the diagonal scale
    scale = np.sqrt(np.outer(np.diag(expected), np.diag(expected)))
    np.testing.assert_allclose(cov_xi / scale, expected / scale, atol=0.03)
    # The unconverted matrix is clearly not GTSAM's covariance (the test can fail).
    wrong = cov_left if order == "wv" else np.linalg.inv(information_left_to_gtsam(info_left, np.eye(4), order))
    assert np.abs(cov_xi / scale - wrong / scale).max() > 0.2


def test_gtsam_graph_marginal_is_the_inverse_information():
    # A BetweenFactor with our information, kf held by a tight prior: the marginal covariance of cur
    # (GTSAM: right perturbation, (rot, trans)) equals the inverse information.
    info = information_left_to_gtsam(_random_information(3, "vw"), T_MEAS, "vw")
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose3(0, gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1e-9)))
    graph.add(gtsam.BetweenFactorPose3(0, 1, gtsam.Pose3(T_MEAS), gtsam.noiseModel.Gaussian.Information(info)))
    values = gtsam.Values()
    values.insert(0, gtsam.Pose3())
    values.insert(1, gtsam.Pose3(T_MEAS))
    cov = gtsam.Marginals(graph, values).marginalCovariance(1)
    np.testing.assert_allclose(cov, np.linalg.inv(info), rtol=1e-6, atol=1e-12)


def test_information_conversion_is_symmetric_psd_and_identity_is_a_permutation():
    info_left = _random_information(4, "vw")
    out = information_left_to_gtsam(info_left, T_MEAS, "vw")
    np.testing.assert_allclose(out, out.T)
    assert np.linalg.eigvalsh(out).min() > 0
    at_identity = information_left_to_gtsam(info_left, np.eye(4), "vw")
    np.testing.assert_allclose(at_identity[:3, :3], info_left[3:, 3:])  # rotation block moves first
    np.testing.assert_allclose(at_identity[3:, 3:], info_left[:3, :3])
    with pytest.raises(ValueError, match="order"):
        information_left_to_gtsam(info_left, T_MEAS, "xyz")


def test_failed_result_returns_the_guess_never_nan():
    r = failed_result(T_MEAS, "diverged", "direct")
    assert not r.success and r.reason == "diverged"
    np.testing.assert_array_equal(r.T_kf_cur, T_MEAS)
    assert np.all(r.information == 0)
    bad = T_MEAS.copy()
    bad[0, 3] = np.nan
    r = failed_result(bad, "not_finite", "direct")
    np.testing.assert_array_equal(r.T_kf_cur, np.eye(4))


def test_align_result_validates_shapes_and_reason():
    with pytest.raises(ValueError, match="T_kf_cur"):
        AlignResult(np.eye(3), np.eye(6), True, "ok")
    with pytest.raises(ValueError, match="reason"):
        AlignResult(np.eye(4), np.eye(6), True, "fine")
    r = AlignResult(T_MEAS, np.eye(6), True, "ok", method="direct")
    np.testing.assert_allclose(r.T_cur_kf @ T_MEAS, np.eye(4), atol=1e-12)
    assert r.summary()["reason"] == "ok"


def test_pose_error_and_inverse():
    np.testing.assert_allclose(invert_se3(T_MEAS) @ T_MEAS, np.eye(4), atol=1e-12)
    dt, dr = pose_error(T_MEAS @ _pose([0, 0, np.radians(2.0)], [0.01, 0, 0]), T_MEAS)
    assert dt == pytest.approx(0.01) and dr == pytest.approx(2.0)
    # retraction: first-order action X + v + w x X
    X = np.array([0.3, -0.2, 1.5])
    v, w = np.array([1e-4, -2e-4, 3e-4]), np.array([2e-4, 1e-4, -1e-4])
    T = se3_retract(v, w)
    np.testing.assert_allclose(T[:3, :3] @ X + T[:3, 3], X + v + np.cross(w, X), atol=1e-7)
