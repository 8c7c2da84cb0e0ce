"""Frame-to-keyframe tracking on rendered views with known motion (the synthetic generator's
renderer, asymmetric K): motion recovered, guesses ordered by pose mode, loss detected without a
NaN pose, movers masked and the keyframe's movers voted by later frames."""

import dataclasses

import numpy as np
import pytest

from sequences.synth import SynthConfig, build_world
from vo.align.result import invert_se3, pose_error
from vo.config import VOConfig
from vo.keyframes import median_valid_depth
from vo.tracker import Tracker, orthonormalized
from se3_helpers import se3_deg as se3


@pytest.fixture(scope="module")
def world():
    w = build_world(SynthConfig(frames=40, width=160, height=120, movers=1, seed=0))
    return w, w.renderer()


def render(world, T_world_cam, mover_frame=None):
    w, r = world
    movers = [] if mover_frame is None else [T[mover_frame] for T in w.T_world_movers]
    f = r.render_frame(T_world_cam, movers)
    return f


def cfg(**kw):
    # has_network: PoseNet modes are resolvable without a checkpoint file (no network runs here)
    return VOConfig(depth="sensor", **kw).resolve(has_depth=True, has_network=True)


def tracker_at(world, T_world_kf, c=None, mover_frame=None):
    kf = render(world, T_world_kf, mover_frame)
    t = Tracker(c or cfg())
    t.set_keyframe(kf.rgb, kf.depth, world[0].K, median_valid_depth(kf.depth))
    return t, kf


def test_recovers_known_motion(world):
    T0 = world[0].T_world_cam[0]
    T_kf_cur = se3((1.0, -2.0, 0.5), (0.03, -0.01, 0.02))
    t, _ = tracker_at(world, T0)
    cur = render(world, T0 @ T_kf_cur)
    out = t.track(cur.rgb, cur.depth)
    assert out.status == "ok" and out.guess == "constant_velocity"
    dt, dr = pose_error(out.T_kf_cur, T_kf_cur)
    assert dt < 2e-3 and dr < 0.1
    # the next frame starts from constant velocity: the same motion again is found at once
    cur2 = render(world, T0 @ T_kf_cur @ T_kf_cur)
    out2 = t.track(cur2.rgb, cur2.depth)
    dt, dr = pose_error(out2.T_kf_cur, T_kf_cur @ T_kf_cur)
    assert out2.status == "ok" and dt < 3e-3 and dr < 0.15


def test_guess_order_follows_pose_mode(world):
    t = Tracker(cfg())
    t.T_kf_prev = se3(t=(0.1, 0, 0))
    t.T_prev_cur_velocity = se3(t=(0.01, 0, 0))
    pn = se3(t=(0, 0.02, 0))
    names = lambda c, p: [n for n, _ in Tracker(c).guesses(p)]  # noqa: E731
    assert names(cfg(pose="align"), pn) == ["constant_velocity", "no_motion"]
    assert names(cfg(pose="both"), pn) == ["posenet", "constant_velocity"]
    assert names(cfg(pose="posenet"), pn) == ["posenet"]
    assert names(cfg(pose="both"), None) == ["constant_velocity", "no_motion"]  # no PoseNet output
    g = dict(t.guesses(None))
    assert np.allclose(g["constant_velocity"], t.T_kf_prev @ t.T_prev_cur_velocity)
    assert np.allclose(g["no_motion"], t.T_kf_prev)


def test_posenet_mode_chains_posenet_without_alignment(world):
    t = Tracker(cfg(pose="posenet"))
    t.T_kf_prev = se3(t=(0.1, 0, 0))
    pn = se3((0, 1, 0), (0, 0.02, 0))
    out = t.track(np.zeros((120, 160, 3), np.uint8), None, pn)
    assert out.status == "posenet" and out.attempts == 0
    assert np.allclose(out.T_kf_cur, se3(t=(0.1, 0, 0)) @ pn)


def test_garbage_frame_is_lost_with_a_finite_pose_then_tracking_resumes(world):
    T0 = world[0].T_world_cam[0]
    step = se3((0.3, 0.2, 0), (0.01, 0, 0.005))
    t, _ = tracker_at(world, T0)
    f1 = render(world, T0 @ step)
    assert t.track(f1.rgb, f1.depth).status == "ok"
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 256, (120, 160, 3), dtype=np.uint8)
    lost = t.track(noise, np.zeros((120, 160), np.float32))
    assert lost.lost and t.consecutive_lost == 1 and lost.attempts == 2  # both guesses tried
    assert np.all(np.isfinite(lost.T_kf_cur))
    # the pose is the constant-velocity guess: one more step
    assert pose_error(lost.T_kf_cur, step @ step)[0] < 3e-3
    f3 = render(world, T0 @ step @ step @ step)
    out = t.track(f3.rgb, f3.depth)
    assert out.status == "ok" and t.consecutive_lost == 0
    assert pose_error(out.T_kf_cur, step @ step @ step)[0] < 3e-3


@pytest.mark.parametrize("bound_deg, expect", [(1.5, "posenet"), (6.0, "ok"), (0.0, "ok")])
def test_alignment_straying_from_posenet_keeps_posenet(world, bound_deg, expect):
    """Pose mode both: an alignment that ends further from PoseNet's guess than the bound is not
    trusted (PoseNet's pose is kept); within the bound, or with the check off (0), it refines."""
    T0 = world[0].T_world_cam[0]
    T_kf_cur = se3((1.0, -2.0, 0.5), (0.03, -0.01, 0.02))
    c = cfg(pose="both")
    c = dataclasses.replace(c, tracker=dataclasses.replace(c.tracker, max_posenet_deviation_deg=bound_deg,
                                                           max_posenet_deviation_ratio=0.0))
    t, _ = tracker_at(world, T0, c)
    pn = T_kf_cur @ se3((0.0, 2.5, 0.0))  # PoseNet 2.5 deg off
    cur = render(world, T0 @ T_kf_cur)
    out = t.track(cur.rgb, cur.depth, pn)
    assert out.status == expect
    if expect == "posenet":
        assert np.allclose(out.T_kf_cur, pn) and out.status == "posenet" and not out.lost  # counted by the loop
    else:
        dt, dr = pose_error(out.T_kf_cur, T_kf_cur)
        assert dt < 3e-3 and dr < 0.2 and out.status != "posenet"


def test_implausible_motion_is_rejected(world):
    c = cfg()
    c = dataclasses.replace(c, tracker=dataclasses.replace(c.tracker, max_frame_translation_ratio=0.001))
    T0 = world[0].T_world_cam[0]
    t, _ = tracker_at(world, T0, c)
    cur = render(world, T0 @ se3(t=(0.05, 0, 0)))
    assert t.track(cur.rgb, cur.depth).lost  # 5 cm > 0.001 x median depth: not believed


def test_mover_masked_in_current_frame_and_voted_in_keyframe(world):
    w = world[0]
    # camera still between the frames, the mover walks: only the mover disagrees
    T0 = w.T_world_cam[10]
    # the depth-consistency mask alone (residual-outlier regions, on by default, also cover where
    # the mover was: conservative, but not what this test measures)
    t, kf = tracker_at(world, T0, cfg(mask_residual_outliers=False), mover_frame=10)
    cur = render(world, T0 @ se3((0.2, 0, 0), (0.005, 0, 0)), mover_frame=28)  # ~38 cm further
    out = t.track(cur.rgb, cur.depth)
    assert out.status == "ok" and out.mask_cur is not None
    gt = cur.mask
    assert gt.mean() > 0.05  # the mover is in view
    inter = (out.mask_cur & gt).sum()
    # the mask covers most of the mover where it moved (its overlap with its old place is consistent)
    assert inter / gt.sum() > 0.5
    assert (out.mask_cur & ~gt).mean() < 0.05  # few static pixels flagged
    # in the keyframe, the part of the mover's old place the current frame sees through
    votes = t.keyframe_mover_votes()
    assert votes is not None and (votes & kf.mask).sum() / kf.mask.sum() > 0.3
    assert (votes & ~kf.mask).mean() < 0.05
    assert pose_error(out.T_kf_cur, se3((0.2, 0, 0), (0.005, 0, 0)))[0] < 3e-3


def test_orthonormalized_projects_onto_se3():
    rng = np.random.default_rng(1)
    T = se3((10, -5, 3), (1, 2, 3))
    T[:3, :3] += 1e-4 * rng.standard_normal((3, 3))
    out = orthonormalized(T)
    R = out[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(out[:3, 3], (1, 2, 3)) and np.allclose(R, T[:3, :3], atol=1e-3)
    assert np.allclose(invert_se3(out) @ out, np.eye(4), atol=1e-12)
