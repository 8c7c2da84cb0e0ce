"""Camera and mover trajectories of the synthetic generator (no rendering: fast, many seeds)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sequences.synth import SynthConfig, build_world, frame_times

SEEDS = range(6)


def _angular_speed_deg_s(T: np.ndarray, fps: float) -> np.ndarray:
    R = np.einsum("nji,njk->nik", T[:-1, :3, :3], T[1:, :3, :3])  # R_prev^T R_next
    cos = np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)
    return np.degrees(np.arccos(cos)) * fps


@pytest.fixture(scope="module")
def worlds():
    # the default (300 frames, 2 movers) for several seeds, plus a long sequence with a crowd
    return [build_world(SynthConfig(seed=s, movers=2)) for s in SEEDS] + [build_world(SynthConfig(seed=1, frames=1800, movers=3))]


def test_camera_is_hand_held_inside_the_free_floor(worlds):
    for w in worlds:
        cfg, T = w.cfg, w.T_world_cam
        assert T.shape == (cfg.frames, 4, 4)
        np.testing.assert_allclose(np.einsum("nji,njk->nik", T[:, :3, :3], T[:, :3, :3]), np.tile(np.eye(3), (cfg.frames, 1, 1)), atol=1e-9)
        assert np.allclose(np.linalg.det(T[:, :3, :3]), 1)
        xy, z = T[:, :2, 3], T[:, 2, 3]
        margin = cfg.furniture_band + cfg.camera_clearance
        half = np.array(cfg.room_size[:2]) / 2 - margin
        assert np.all(np.abs(xy) <= half + 0.01)  # never in the furniture band, let alone in furniture
        assert z.min() >= cfg.camera_height[0] - 0.01 and z.max() <= cfg.camera_height[1] + 0.01
        speed = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1) * cfg.fps
        assert 0.1 < speed.mean() < 0.6 and speed.max() < 1.2  # hand-held speeds
        rot = _angular_speed_deg_s(T, cfg.fps)
        assert rot.max() <= cfg.camera_max_rotation_deg_s
        # consecutive frames overlap strongly: < 4 cm and < 1 degree apart at 30 fps
        assert speed.max() / cfg.fps < 0.04 and rot.max() / cfg.fps < 1.0
        # upright: the image x axis stays near horizontal (small roll); looking slightly down
        assert np.degrees(np.arcsin(np.abs(T[:, 2, 0]))).max() < cfg.camera_roll_amp_deg + 1.5
        pitch = np.degrees(np.arcsin(-T[:, 2, 2]))  # elevation of the optical axis below horizontal
        assert np.all(np.abs(pitch + cfg.camera_pitch_deg) < cfg.camera_pitch_amp_deg + 1.5)


def test_camera_motion_is_not_degenerate(worlds):
    # it translates (a monocular baseline) and turns, and differs between seeds
    for w in worlds:
        path = w.T_world_cam[:, :3, 3]
        assert np.linalg.norm(path.max(0) - path.min(0)) > 0.3
        assert _angular_speed_deg_s(w.T_world_cam, w.cfg.fps).mean() > 1.0
    assert not np.allclose(worlds[0].T_world_cam, worlds[1].T_world_cam)


def test_rotation_bound_holds_when_tight():
    cfg = SynthConfig(seed=3, movers=0, camera_max_rotation_deg_s=4.0)
    T = build_world(cfg).T_world_cam
    assert _angular_speed_deg_s(T, cfg.fps).max() <= 4.0


def test_camera_and_scene_do_not_depend_on_movers_or_length():
    a = build_world(SynthConfig(seed=5, frames=40, movers=0))
    b = build_world(SynthConfig(seed=5, frames=300, movers=3))
    np.testing.assert_array_equal(a.T_world_cam, b.T_world_cam[:40])
    assert [s.name for s in a.scene.surfaces] == [s.name for s in b.scene.surfaces]
    np.testing.assert_array_equal(a.scene.mesh()[0], b.scene.mesh()[0])


def test_movers_walk_the_free_floor_clear_of_camera_and_each_other(worlds):
    for w in worlds:
        cfg = w.cfg
        assert len(w.T_world_movers) == cfg.movers
        cam = w.T_world_cam[:, :2, 3]
        for m, (model, T) in enumerate(zip(w.movers, w.T_world_movers)):
            xy = T[:, :2, 3]
            assert np.all(xy >= w.scene.free_min + model.radius) and np.all(xy <= w.scene.free_max - model.radius)
            assert np.linalg.norm(xy - cam, axis=1).min() >= cfg.mover_camera_clearance
            for other, T_o in zip(w.movers[:m], w.T_world_movers[:m]):
                assert np.linalg.norm(xy - T_o[:, :2, 3], axis=1).min() >= model.radius + other.radius
            vel = np.gradient(xy, axis=0) * cfg.fps
            speed = np.linalg.norm(vel, axis=1)
            assert 0.5 * cfg.mover_speed < speed.mean() < 1.3 * cfg.mover_speed
            assert speed.max() < 1.6 * cfg.mover_speed
            # they face where they walk (heading within 35 degrees of the velocity while walking)
            walking = speed > 0.6 * cfg.mover_speed
            heading = T[:, :2, 0]
            cos = np.einsum("ij,ij->i", heading[walking], vel[walking]) / speed[walking]
            assert np.quantile(cos, 0.9) > np.cos(np.deg2rad(35)) and np.median(cos) > 0.95


def test_furniture_stays_in_the_band_along_the_walls(worlds):
    for w in worlds:
        assert len(w.scene.footprints) >= 6  # table, shelves, cabinet, ... boxes
        for name, lo, hi, h in w.scene.footprints:
            inside_free = np.all(hi > w.scene.free_min) and np.all(lo < w.scene.free_max)
            assert not inside_free, name
            assert np.all(lo >= -np.array(w.cfg.room_size[:2]) / 2) and np.all(hi <= np.array(w.cfg.room_size[:2]) / 2)
        for (_, lo_a, hi_a, _), (_, lo_b, hi_b, _) in zip(w.scene.footprints, w.scene.footprints[1:]):
            assert not (np.all(hi_a > lo_b) and np.all(lo_a < hi_b))  # no two pieces overlap


def test_movers_cross_the_view(worlds):
    """Most frames see a mover (its centre at chest height projects into the image)."""
    for w in worlds:
        cfg = w.cfg
        seen = np.zeros(cfg.frames, bool)
        T_cam_world = np.linalg.inv(w.T_world_cam)
        for T in w.T_world_movers:
            chest = T[:, :, 3] + [0, 0, 1.2, 0]
            c = np.einsum("nij,nj->ni", T_cam_world, chest)[:, :3]
            uv = c @ w.K.T
            u, v = uv[:, 0] / uv[:, 2], uv[:, 1] / uv[:, 2]
            seen |= (c[:, 2] > 0.3) & (u >= 0) & (u < cfg.width) & (v >= 0) & (v < cfg.height)
        assert seen.mean() > 0.4, seen.mean()


def test_frame_times():
    cfg = SynthConfig(frames=5, fps=15.0, start_time=2.0)
    np.testing.assert_allclose(frame_times(cfg), [2.0, 2 + 1 / 15, 2 + 2 / 15, 2.2, 2 + 4 / 15])


def test_impossible_crowd_is_a_clear_error():
    # a small room: no spot on its free floor keeps the clearance from the camera
    with pytest.raises(ValueError, match="could not route 2 movers .* fewer movers or a larger room_size"):
        build_world(SynthConfig(seed=0, movers=2, room_size=(3.6, 3.6, 2.8)))


@pytest.mark.parametrize(
    "field, value, needle",
    [
        ("frames", 2, "frames"),
        ("width", 8, "width/height"),
        ("movers", -1, "movers"),
        ("fps", 0.0, "fps"),
        ("room_size", (3.0, 3.0, 2.5), "room_size"),
        ("camera_height", (1.5, 1.2), "camera_height"),
        ("pseudo_scale_range", (0.0, 1.0), "pseudo_scale_range"),
    ],
)
def test_config_validation_names_the_field(field, value, needle):
    cfg = dataclasses.replace(SynthConfig(), **{field: value})
    with pytest.raises(ValueError, match=needle):
        cfg.validate()
