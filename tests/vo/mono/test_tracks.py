"""KeyframeTracks: points carried from keyframe to keyframe by flow + KLT, spawned one per grid
cell, ended by invalid flow, movers and keyframes made without geometry."""

import cv2
import numpy as np
import pytest

from vo.mono.config import TrackConfig
from vo.mono.tracks import KeyframeTracks

H, W = 96, 128
SHIFT = (3.25, -1.5)  # (u, v) px, sub-pixel on purpose


def _texture(seed=0):
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (H, W)).astype(np.float32), (0, 0), 1.5)
    return cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)


def _shifted(img, du, dv):
    M = np.float32([[1, 0, du], [0, 1, dv]])
    return cv2.warpAffine(img, M, (W, H), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)


@pytest.fixture()
def pair():
    a = _texture()
    return a, _shifted(a, *SHIFT)


def test_tracks_follow_a_known_shift(pair):
    a, b = pair
    cfg = TrackConfig(grid_step_px=8, border_px=4)
    tr = KeyframeTracks(cfg)
    depth = np.full((H, W), 2.0, np.float32)
    tr.add_keyframe(0, a, depth)
    n0 = len(tr)
    assert n0 == len(range(4, H - 4, 8)) * len(range(4, W - 4, 8))
    start = tr.active_uv.copy()
    flow = np.zeros((H, W, 2), np.float32)
    flow[...] = np.round(SHIFT)  # a coarse flow: KLT makes it sub-pixel
    tr.add_keyframe(1, b, depth, flow_from_prev=flow, valid_from_prev=np.ones((H, W), bool))
    t = tr.table()
    in1 = t.obs_kf == 1
    carried = t.obs_track[in1] < n0
    ids = t.obs_track[in1][carried]
    err = t.obs_uv[in1][carried] - (start[ids] + SHIFT)
    assert carried.sum() > 0.8 * n0  # those shifted out of the image (or into the border) end
    assert np.median(np.linalg.norm(err, axis=1)) < 0.05
    # one track per grid cell: the cells carried tracks landed in spawned nothing
    assert len(tr) - n0 < n0
    assert np.all(t.anchor_kf[:n0] == 0) and np.all(t.anchor_kf[n0:] == 1)
    np.testing.assert_array_equal(t.observations_per_track()[ids], 2)


def test_invalid_flow_and_movers_end_tracks(pair):
    a, b = pair
    tr = KeyframeTracks(TrackConfig(grid_step_px=8))
    depth = np.full((H, W), 2.0, np.float32)
    hole = np.zeros((H, W), bool)
    hole[:, : W // 2] = True  # the left half has depth 0: no track is spawned there
    tr.add_keyframe(0, a, np.where(hole, 0.0, depth))
    assert np.all(tr.active_uv[:, 0] >= W // 2)
    n0 = len(tr)
    flow = np.zeros((H, W, 2), np.float32) + np.float32(SHIFT)
    valid = np.ones((H, W), bool)
    valid[: H // 2] = False  # flow invalid in the top half
    movers = np.zeros((H, W), bool)
    movers[:, 3 * W // 4 :] = True  # movers on the right quarter
    tr.add_keyframe(1, b, depth, flow_from_prev=flow, valid_from_prev=valid, exclude_prev=movers)
    t = tr.table()
    start = t.obs_uv[t.obs_kf == 0]
    ids = t.obs_track[(t.obs_kf == 1) & (t.obs_track < n0)]
    kept = start[ids]
    assert len(ids) > 0
    assert np.all(kept[:, 1] >= H // 2 - 1) and np.all(kept[:, 0] < 3 * W // 4 + 1)
    # a keyframe made without geometry (no flow) ends every track
    tr.add_keyframe(2, a, depth)
    t = tr.table()
    assert np.all(t.obs_track[t.obs_kf == 2] >= len(t.anchor_kf) - np.sum(t.anchor_kf == 2))


def test_grid_step_from_the_image_size():
    """About points_per_keyframe grid points at any size (the tuned steps: 4 px at 160x128, 5 px at
    320x96, 8 px at 320x256), unless grid_step_px is given."""
    c = TrackConfig()
    assert (c.step_for(128, 160), c.step_for(96, 320), c.step_for(256, 320)) == (4, 5, 8)
    assert TrackConfig(grid_step_px=3).step_for(256, 320) == 3


def test_config_refuses_bad_values():
    with pytest.raises(ValueError, match="grid_step_px"):
        TrackConfig(grid_step_px=-1)
    with pytest.raises(ValueError, match="points_per_keyframe"):
        TrackConfig(points_per_keyframe=0)
