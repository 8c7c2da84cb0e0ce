"""Bundle adjustment of keyframes (vo.mono.bundle): known motions recovered from edges whose
directions are off, lengths kept (the network's scale), outliers dropped, nothing applied when
nothing constrains it, and the frames between keyframes following their keyframes."""

import numpy as np
import pytest
from se3_helpers import se3_deg

from vo.mono.bundle import _landmarks, bundle_adjust, spread_corrections
from vo.mono.config import BundleConfig
from vo.mono.tracks import TrackTable

# asymmetric on purpose (fx != fy, off-centre principal point)
K = np.array([[262.0, 0.0, 163.7], [0.0, 251.0, 117.2], [0.0, 0.0, 1.0]])
H, W = 240, 320


def _angle_deg(a, b):
    return float(np.degrees(np.arccos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1, 1))))


def _truth(n=8):
    """Keyframes sliding sideways and forward while turning a little (T_world_kf)."""
    T = [np.eye(4)]
    for i in range(1, n):
        T.append(T[-1] @ se3_deg((0.4, -1.5, 0.3), (0.06, 0.005 * (-1) ** i, 0.03)))
    return T


def _observe(T_world_kf, rng, noise_px=0.3, flatten=0.3):
    """Points spread in front of the run; each seen by every keyframe it projects into (a track
    anchored at its first), anchor depth compressed like a weak DepthNet's (d_ref * (d/d_ref)^flatten)."""
    P = np.column_stack([rng.uniform(-2.5, 3.0, 1500), rng.uniform(-1.2, 1.2, 1500), rng.uniform(2.0, 6.0, 1500)])
    obs_t, obs_k, obs_uv, anchor_k, anchor_d = [], [], [], [], []
    for j, X in enumerate(P):
        seen = []
        for k, T in enumerate(T_world_kf):
            p = T[:3, :3].T @ (X - T[:3, 3])
            if p[2] <= 0.1:
                continue
            uv = (K @ p)[:2] / p[2]
            if 4 <= uv[0] <= W - 5 and 4 <= uv[1] <= H - 5:
                seen.append((k, uv + rng.normal(0, noise_px, 2), p[2]))
        if len(seen) < 3:
            continue
        t = len(anchor_k)
        anchor_k.append(seen[0][0])
        anchor_d.append(3.5 * (seen[0][2] / 3.5) ** flatten)
        for k, uv, _ in seen:
            obs_t.append(t), obs_k.append(k), obs_uv.append(uv)
    return TrackTable(np.array(obs_t), np.array(obs_k), np.array(obs_uv), np.array(anchor_k), np.array(anchor_d, float))


def _perturbed(T_true, rng, dir_deg=8.0, rot_deg=0.5):
    """The chain with every edge's direction turned by ``dir_deg`` and rotation by ``rot_deg``,
    lengths kept: two-view geometry with little parallax."""
    out = [T_true[0].copy()]
    for a, b in zip(T_true[:-1], T_true[1:]):
        e = np.linalg.inv(a) @ b
        axis = np.cross(e[:3, 3], rng.normal(size=3))
        R_dir = se3_deg(dir_deg * axis / np.linalg.norm(axis), (0, 0, 0))[:3, :3]
        noisy = e.copy()
        noisy[:3, 3] = R_dir @ e[:3, 3]
        noisy = noisy @ se3_deg(rng.normal(size=3) * rot_deg / np.sqrt(3), (0, 0, 0))
        out.append(out[-1] @ noisy)
    return out


def _edge_errors(T, T_true):
    dirs, lens = [], []
    for a, b, ta, tb in zip(T[:-1], T[1:], T_true[:-1], T_true[1:]):
        e, g = np.linalg.inv(a) @ b, np.linalg.inv(ta) @ tb
        dirs.append(_angle_deg(e[:3, 3], g[:3, 3]))
        lens.append(np.linalg.norm(e[:3, 3]) / np.linalg.norm(g[:3, 3]))
    return np.array(dirs), np.array(lens)


@pytest.fixture(scope="module")
def problem():
    rng = np.random.default_rng(7)
    T_true = _truth()
    return T_true, _observe(T_true, rng), _perturbed(T_true, rng)


def test_directions_recovered_and_lengths_kept(problem):
    T_true, table, T_noisy = problem
    dir_before, _ = _edge_errors(T_noisy, T_true)
    res = bundle_adjust(table, dict(enumerate(T_noisy)), None, K, BundleConfig())
    assert res.applied and res.reason == "ok"
    T = [res.T_world_kf[k] for k in range(len(T_true))]
    dir_after, len_after = _edge_errors(T, T_true)
    assert dir_before.min() > 7.0
    assert dir_after.max() < 1.5, dir_after  # geometry over many keyframes settles the direction
    assert np.all(np.abs(len_after - 1.0) < 0.05), len_after  # the length prior keeps the network's scale
    assert res.rms_px_after < 0.6 and res.landmarks > 300 and res.observations >= 3 * res.landmarks
    np.testing.assert_allclose(T[0], T_noisy[0], atol=1e-6)  # the gauge: the first keyframe stays
    rec = res.record()
    assert rec["applied"] is True and rec["landmarks"] == res.landmarks


def test_outliers_are_dropped(problem):
    T_true, table, T_noisy = problem
    rng = np.random.default_rng(1)
    bad = rng.choice(len(table.obs_uv), len(table.obs_uv) // 20, replace=False)
    uv = table.obs_uv.copy()
    uv[bad] += rng.choice([-1, 1], (len(bad), 2)) * rng.uniform(15, 30, (len(bad), 2))
    t2 = TrackTable(table.obs_track, table.obs_kf, uv, table.anchor_kf, table.anchor_depth)
    res = bundle_adjust(t2, dict(enumerate(T_noisy)), None, K, BundleConfig())
    assert res.applied
    assert res.outliers >= 0.9 * len(bad)
    dir_after, _ = _edge_errors([res.T_world_kf[k] for k in range(len(T_true))], T_true)
    assert dir_after.max() < 2.0, dir_after


def test_sim3_scales_place_the_landmarks(problem):
    """Keyframe depth in units 4x world: the keyframes' Sim(3) scales (world per unit) bring the
    anchor depths into the world, and the result is the same."""
    T_true, table, T_noisy = problem
    t4 = TrackTable(table.obs_track, table.obs_kf, table.obs_uv, table.anchor_kf, table.anchor_depth * 4.0)
    poses, scales = dict(enumerate(T_noisy)), {k: 0.25 for k in range(len(T_true))}
    # the landmarks start where they start without the factor 4 (the solve alone could hide an ignored scale)
    _, X4, _ = _landmarks(t4, set(poses), poses, scales, K, BundleConfig())
    _, X1, _ = _landmarks(table, set(poses), poses, None, K, BundleConfig())
    np.testing.assert_allclose(X4, X1, rtol=1e-12, atol=1e-12)
    res = bundle_adjust(t4, dict(enumerate(T_noisy)), {k: 0.25 for k in range(len(T_true))}, K, BundleConfig())
    ref = bundle_adjust(table, dict(enumerate(T_noisy)), None, K, BundleConfig())
    for k in range(len(T_true)):
        np.testing.assert_allclose(res.T_world_kf[k], ref.T_world_kf[k], atol=1e-6)


def test_a_turning_camera_that_stands_still():
    """Pure rotation (edges of ~1 mm): rotations off by ~0.3 deg are corrected, translations stay
    near the edges' (tiny) lengths rather than blowing up."""
    T_true = [np.eye(4)]
    for _ in range(6):
        T_true.append(T_true[-1] @ se3_deg((0.3, 2.0, 0.1), (0, 0, 0)))
    rng = np.random.default_rng(0)
    table = _observe(T_true, rng)
    noisy = [T_true[0]] + [T @ se3_deg(rng.normal(size=3) * 0.3, (0.001, 0, 0)) for T in T_true[1:]]
    res = bundle_adjust(table, dict(enumerate(noisy)), None, K, BundleConfig())
    assert res.applied
    for k, T in enumerate(T_true):
        e = np.linalg.inv(res.T_world_kf[k]) @ T
        assert np.degrees(np.arccos(np.clip((np.trace(e[:3, :3]) - 1) / 2, -1, 1))) < 0.06
        assert np.linalg.norm(e[:3, 3]) < 0.002


def test_nothing_to_adjust_leaves_the_poses():
    T = dict(enumerate(_truth(5)))
    empty = TrackTable(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros(0))
    res = bundle_adjust(empty, T, None, K, BundleConfig())
    assert not res.applied and res.reason == "too_few_landmarks"
    for k in T:
        np.testing.assert_array_equal(res.T_world_kf[k], T[k])
    two = bundle_adjust(empty, {0: T[0], 1: T[1]}, None, K, BundleConfig())
    assert not two.applied and two.reason == "too_few_keyframes"


def test_config_refuses_bad_values():
    with pytest.raises(ValueError, match="min_observations"):
        BundleConfig(min_observations=1)
    with pytest.raises(ValueError, match="sigmas"):
        BundleConfig(length_sigma_ratio=0.0)


def test_frames_between_keyframes_follow_both():
    """Keyframe 1 moved 10 cm along x by the adjustment, keyframe 0 not: a frame halfway between
    them moves 5 cm, one at keyframe 0 stays; frames of the last keyframe follow it rigidly."""
    kf_before = {0: np.eye(4), 1: se3_deg((0, 0, 0), (1.0, 0, 0)), 2: se3_deg((0, 0, 0), (2.0, 0, 0))}
    kf_after = {0: np.eye(4), 1: se3_deg((0, 0, 0), (1.1, 0, 0)), 2: se3_deg((0, 0, 0), (2.1, 0, 0))}
    kf_index = {0: 0, 1: 10, 2: 20}
    refs = {0: (0, np.eye(4)), 5: (0, se3_deg((0, 0, 0), (0.5, 0, 0))), 15: (1, se3_deg((0, 0, 0), (0.5, 0, 0))),
            25: (2, se3_deg((0, 0, 0), (0.5, 0, 0)))}
    frame_index = {f: f for f in refs}
    before = {f: kf_before[k] @ T for f, (k, T) in refs.items()}
    attached = {f: kf_after[k] @ T for f, (k, T) in refs.items()}
    out = spread_corrections(refs, frame_index, kf_index, attached, before, kf_before, kf_after)
    np.testing.assert_allclose(out[0], np.eye(4), atol=1e-12)
    assert out[5][0, 3] == pytest.approx(0.55)  # halfway: half of keyframe 1's 10 cm
    assert out[15][0, 3] == pytest.approx(1.6)  # kf 1 and kf 2 moved alike: rigidly along
    assert out[25][0, 3] == pytest.approx(2.6)
