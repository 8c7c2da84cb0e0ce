"""Pose-graph edge measurements and the pipeline's pose algebra: conditioned information, fixed
sigmas, the Sim(3) depth-unit scale between keyframes, world composition in keyframe units."""

import gtsam
import numpy as np
import pytest
import torch

from depth.geometry import backproject, project, transform_points
from vo.config import EdgeConfig
from vo.edges import condition_information, relative_depth_scale, sigma_information
from vo.loop_closure import LoopClosureConfig, LoopClosureDetector
from vo.descriptors import NetworkDescriptors
from vo.poses import compose_world, relative_in_units
from vo.pose_graph import PoseGraph, PoseGraphConfig
from se3_helpers import se3_deg as se3

K = np.array([[120.0, 0, 78.3], [0, 118.0, 61.1], [0, 0, 1]])  # asymmetric on purpose


def test_sigma_information_is_gtsam_ordered():
    info = sigma_information(0.01, 0.002)
    assert np.allclose(np.diag(info), [1 / 0.002**2] * 3 + [1 / 0.01**2] * 3)  # (rotation, translation)
    # GTSAM agrees: the marginal of a single prior with this information has these sigmas
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.PriorFactorPose3(1, gtsam.Pose3(), gtsam.noiseModel.Gaussian.Information(info)))
    v = gtsam.Values()
    v.insert(1, gtsam.Pose3())
    cov = gtsam.Marginals(g, v).marginalCovariance(1)
    assert np.allclose(np.sqrt(np.diag(cov)), [0.002] * 3 + [0.01] * 3)
    with pytest.raises(ValueError):
        sigma_information(0.0, 0.1)


def test_condition_information_floors_and_inflates():
    cfg = EdgeConfig(information_inflation=4.0, trans_sigma_floor_ratio=0.005, rot_sigma_floor_deg=0.1)
    rng = np.random.default_rng(0)
    A = rng.standard_normal((6, 6))
    info = (A @ A.T + 6 * np.eye(6)) * 1e8  # an over-confident alignment (sigmas ~1e-5)
    out = condition_information(info, median_depth=2.0, cfg=cfg)
    cov = np.linalg.inv(out)
    expected = 4.0 * np.linalg.inv(info) + np.diag([np.radians(0.1) ** 2] * 3 + [0.01**2] * 3)
    assert np.allclose(cov, expected, rtol=1e-6, atol=1e-14)
    sig = np.sqrt(np.diag(cov))
    assert np.all(sig[:3] >= np.radians(0.1)) and np.all(sig[3:] >= 0.01)  # floor: 0.005 x 2 m
    assert np.allclose(out, out.T) and np.linalg.eigvalsh(out).min() > 0


def test_condition_information_handles_an_unconstrained_direction():
    info = np.diag([1e6, 1e6, 1e6, 1e6, 1e6, 0.0])  # no information along one translation axis
    out = condition_information(info, 1.0, EdgeConfig())
    assert np.all(np.isfinite(out)) and np.linalg.eigvalsh(out).min() > 0
    assert out[5, 5] < 1e-6  # stays (almost) unconstrained
    with pytest.raises(ValueError, match="finite"):
        condition_information(np.full((6, 6), np.nan), 1.0, EdgeConfig())


def _render_plane_depth(T_cam_world, h=96, w=128):
    """Depth of a tilted plane z = 2 + 0.3 x (world) seen by a camera: analytic ray casting."""
    T_world_cam = np.linalg.inv(T_cam_world)
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)  # camera, z = 1
    R, c = T_world_cam[:3, :3], T_world_cam[:3, 3]
    d = rays @ R.T  # world directions (per unit camera z)
    n = np.array([-0.3, 0.0, 1.0])  # plane n.X = 2
    z = (2.0 - n @ c) / (d @ n)
    return np.where(z > 0, z, 0).astype(np.float32)


def test_relative_depth_scale_recovers_the_unit_ratio():
    T_wi = np.eye(4)
    T_wj = se3((2, -3, 1), (0.1, -0.05, 0.05))
    di = _render_plane_depth(np.linalg.inv(T_wi))
    dj = _render_plane_depth(np.linalg.inv(T_wj))
    # j's depth is in units 1.7x smaller than i's: scale_i_j = 1.7 turns j's values into i's
    dj_units = dj / 1.7
    T_j_i = np.linalg.inv(T_wj) @ T_wi
    s, n = relative_depth_scale(di, dj_units, T_j_i, K)
    assert n > 5000 and s == pytest.approx(1.7, rel=2e-3)
    # and the graph convention: a point of j in j's units times scale_i_j is in i's units
    pts_j = backproject(torch.from_numpy(dj_units)[None, None], torch.as_tensor(K))
    pts_i = transform_points(torch.as_tensor(np.linalg.inv(T_j_i), dtype=torch.float32)[None], pts_j * s)
    _, z = project(pts_i, torch.as_tensor(K))
    ok = dj_units[None, None] > 0
    assert torch.median(z[torch.from_numpy(ok)]) > 1.5  # in i's (metric) units, the plane is ~2 m away


def test_relative_depth_scale_needs_overlap():
    d = np.ones((20, 20), np.float32)
    s, n = relative_depth_scale(d, np.zeros_like(d), np.eye(4), K)
    assert (s, n) == (1.0, 0)


def test_compose_and_relative_are_inverse_in_keyframe_units():
    T_wa = se3((5, 10, -3), (1, 2, 3))
    T_a_x = se3((1, 2, 3), (0.2, -0.1, 0.3))  # translation in a's units
    s = 2.5
    T_wx = compose_world(T_wa, s, T_a_x)
    assert np.allclose(T_wx[:3, 3], T_wa[:3, 3] + s * T_wa[:3, :3] @ T_a_x[:3, 3])
    assert np.allclose(relative_in_units(T_wa, s, T_wx), T_a_x)
    assert np.allclose(compose_world(T_wa, 1.0, T_a_x), T_wa @ T_a_x)  # SE(3): plain composition


def test_compose_world_matches_the_pose_graph_sim3_convention():
    """A keyframe pair in the Sim(3) graph: the graph's pose of j equals compose_world of i."""
    g = PoseGraph(PoseGraphConfig(use_sim3=True))
    T_wi, s_wi = se3((0, 20, 0), (1, 0, 0)), 2.0
    T_i_j, s_ij = se3((3, 0, 1), (0.3, 0.1, -0.2)), 1.25
    T_wj = compose_world(T_wi, s_wi, T_i_j)
    g.add_keyframe(0, T_wi, s_wi)
    g.add_keyframe(1, np.eye(4), 1.0)  # a bad initial guess: the edge decides
    g.add_edge(0, 1, T_i_j, np.eye(6) * 1e4, scale_i_j=s_ij)
    g.update()
    g.optimize_full()
    assert np.allclose(g.T_world(1), T_wj, atol=1e-6)
    assert g.scale(1) == pytest.approx(s_wi * s_ij, rel=1e-6)


def test_network_descriptors_are_centred_after_calibration():
    det = LoopClosureDetector(LoopClosureConfig(min_gap_keyframes=2, min_gap_seconds=0, similarity_threshold=0.5, top_k=1))
    nd = NetworkDescriptors(det, calibration=4)
    rng = np.random.default_rng(0)
    common = np.abs(rng.standard_normal(64)) * 5  # pooled ReLU features: one large shared part
    places = [np.abs(rng.standard_normal(64)) for _ in range(4)]
    for k, p in enumerate(places):
        assert nd.query(common + p, k, float(k)) == []  # nothing before the mean is known
        nd.add(k, common + p, float(k))
    assert nd.mean is not None and len(det) == 4
    raw = [(common + p) / np.linalg.norm(common + p) for p in places]
    assert min(raw[0] @ r for r in raw[1:]) > 0.8  # raw features: every place looks alike
    hits = nd.query(common + places[0] + 0.05 * rng.standard_normal(64), 10, 10.0)
    assert hits and hits[0][0] == 0  # centred: the revisited place is found


def test_condition_information_uses_the_monocular_floors_in_sim3():
    cfg = EdgeConfig(trans_sigma_floor_ratio=0.004, rot_sigma_floor_deg=0.15, sim3_trans_sigma_floor_ratio=0.02,
                     sim3_rot_sigma_floor_deg=0.5, information_inflation=1.0)
    huge = np.eye(6) * 1e12
    se3_sig = np.sqrt(np.diag(np.linalg.inv(condition_information(huge, 0.5, cfg))))
    sim3_sig = np.sqrt(np.diag(np.linalg.inv(condition_information(huge, 0.5, cfg, sim3=True))))
    assert np.allclose(se3_sig, [np.radians(0.15)] * 3 + [0.002] * 3, rtol=1e-3)
    assert np.allclose(sim3_sig, [np.radians(0.5)] * 3 + [0.01] * 3, rtol=1e-3)
