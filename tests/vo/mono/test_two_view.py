"""FlowAligner (two keyframes, flow geometry behind the aligner interface) and the direction-weighted
edge information it gives."""

import numpy as np
import pytest

from vo.align.result import pose_error
from vo.config import VOConfig
from vo.edges import direction_information
from vo.mono.correspondences import DenseFlow
from vo.mono.movers import rigid_flow
from vo.mono.two_view import FlowAligner


def test_flow_aligner_recovers_a_keyframe_gap_from_its_guess(sc, scene):
    """12 cm and 6 deg apart (two keyframes' worth): from the graph's guess (3 cm, 1 deg off) the
    pose is recovered in the keyframe's depth units (2x metres); without a model it fails cleanly."""
    kf = scene.render(np.eye(4))
    T = sc.pose((2.0, -5.0, 1.0), (0.12, -0.03, 0.05))
    cur = scene.render(T)
    a = FlowAligner(VOConfig())
    a.set_keyframe(kf.image, kf.depth * 2.0, sc.K)
    T_units = T.copy()
    T_units[:3, 3] *= 2.0
    guess = T_units @ sc.pose((1.0, 0.0, 0.0), (0.03, 0.0, 0.0))
    r = a.align(cur.image, None, guess)
    assert r.success and r.method == "flow"
    dt, dr = pose_error(r.T_kf_cur, T_units)
    assert dt < 0.05 * np.linalg.norm(T_units[:3, 3]) and dr < 0.2, (dt, dr)
    assert r.information.shape == (6, 6) and np.all(np.linalg.eigvalsh(r.information) > 0)
    bad = a.align(np.full_like(cur.image, 128), None, guess)
    assert not bad.success and np.allclose(bad.T_kf_cur, guess)


def test_dis_starts_from_an_initial_flow(sc, scene):
    """The rigid flow of the true pose as DIS's start: the flow of a large motion comes out right."""
    kf = scene.render(np.eye(4))
    T = sc.pose((1.0, -4.0, 0.5), (0.15, -0.02, 0.04))
    cur = scene.render(T)
    truth, ok = rigid_flow(kf.depth, np.linalg.inv(T), sc.K)
    from vo.mono.correspondences import to_gray

    dense = DenseFlow(VOConfig().mono.flow)
    fwd, valid = dense.flow_checked(to_gray(kf.image), to_gray(cur.image), init=truth)
    good = ok & valid
    assert good.mean() > 0.3
    assert np.median(np.linalg.norm(fwd[good] - truth[good], axis=1)) < 0.5


def test_direction_information_is_weak_along_the_translation_only():
    T = np.eye(4)
    c, s = np.cos(0.3), np.sin(0.3)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [0.3, -0.1, 0.2]
    info = direction_information(T, 0.01, 1.0, np.radians(0.3))
    d = T[:3, :3].T @ T[:3, 3]
    d /= np.linalg.norm(d)
    assert d @ info[3:, 3:] @ d == pytest.approx(1.0)  # 1 / along_sigma^2, in frame j
    perp = np.cross(d, [0.0, 0.0, 1.0])
    perp /= np.linalg.norm(perp)
    assert perp @ info[3:, 3:] @ perp == pytest.approx(1e4)
    assert np.allclose(np.diag(info)[:3], 1 / np.radians(0.3) ** 2)
    with pytest.raises(ValueError):
        direction_information(T, 0.0, 1.0, 0.1)
