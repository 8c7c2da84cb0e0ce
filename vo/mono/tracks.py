"""``KeyframeTracks``: points followed from keyframe to keyframe, for bundle adjustment.

Each keyframe spawns tracks on a grid of its pixels (``TrackConfig.step_for``) that have (calibrated) DepthNet depth and are
not movers; a track's first keyframe is its anchor, and the anchor's depth there initialises the
landmark (``vo.mono.bundle``). When the next keyframe is made, every active track is carried into
it by the dense flow the tracker computed between the two (bilinear at the track's sub-pixel
position), then re-tracked by KLT from the old keyframe's image (sub-pixel, no drift from the
chained flow); a track whose flow was invalid there, that lies on a mover of the old keyframe, or
that KLT loses, ends. A keyframe made without geometry (after tracking loss, or PoseNet) ends every
track. The grid cells a carried track occupies spawn nothing, so points stay spread.

Memory: a few small arrays per keyframe (observations as float32 pixels), flat in the number of
frames between keyframes.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vo.mono.config import TrackConfig
from vo.mono.correspondences import klt_from_guess


@dataclass
class TrackTable:
    """Every observation, as arrays (what ``vo.mono.bundle`` reads)."""

    obs_track: np.ndarray  # (M,) int64 track id of each observation
    obs_kf: np.ndarray  # (M,) int64 keyframe id
    obs_uv: np.ndarray  # (M, 2) float64 pixel
    anchor_kf: np.ndarray  # (T,) int64 keyframe a track was spawned in (its first observation)
    anchor_depth: np.ndarray  # (T,) float64 that keyframe's depth at the track (its own units)

    @property
    def num_tracks(self) -> int:
        return len(self.anchor_kf)

    def observations_per_track(self) -> np.ndarray:
        return np.bincount(self.obs_track, minlength=self.num_tracks)


class KeyframeTracks:
    """Tracks over keyframes (see the module docstring)."""

    def __init__(self, cfg: TrackConfig):
        self.cfg = cfg
        self._obs_track: list[np.ndarray] = []
        self._obs_kf: list[np.ndarray] = []
        self._obs_uv: list[np.ndarray] = []
        self._anchor_kf: list[np.ndarray] = []
        self._anchor_depth: list[np.ndarray] = []
        self._next_id = 0
        self.kf_gray: np.ndarray | None = None  # the keyframe the active tracks were last seen in
        self.active_ids = np.zeros(0, np.int64)
        self.active_uv = np.zeros((0, 2), np.float32)

    def __len__(self) -> int:
        return self._next_id

    def _observe(self, ids: np.ndarray, kf_id: int, uv: np.ndarray) -> None:
        if len(ids):
            self._obs_track.append(ids.astype(np.int64))
            self._obs_kf.append(np.full(len(ids), kf_id, np.int64))
            self._obs_uv.append(np.asarray(uv, np.float32))

    def add_keyframe(
        self,
        kf_id: int,
        gray: np.ndarray,
        depth: np.ndarray,
        exclude: np.ndarray | None = None,
        flow_from_prev: np.ndarray | None = None,
        valid_from_prev: np.ndarray | None = None,
        exclude_prev: np.ndarray | None = None,
    ) -> None:
        """Keyframe ``kf_id`` (``gray`` uint8 image, ``depth`` its depth, ``exclude`` its movers).
        ``flow_from_prev`` / ``valid_from_prev``: the dense flow from the previous keyframe to this
        one and where it is valid (None: no geometric link, every track ends);
        ``exclude_prev``: the previous keyframe's movers as finally voted."""
        gray = np.ascontiguousarray(gray)
        if flow_from_prev is not None and self.kf_gray is not None and len(self.active_ids):
            ids, uv = self._carry(gray, flow_from_prev, valid_from_prev, exclude_prev)
        else:
            ids, uv = np.zeros(0, np.int64), np.zeros((0, 2), np.float32)
        self._observe(ids, kf_id, uv)
        new_ids, new_uv = self._spawn(kf_id, depth, exclude, uv)
        self.active_ids = np.concatenate([ids, new_ids])
        self.active_uv = np.concatenate([uv, new_uv]).astype(np.float32)
        self.kf_gray = gray

    def _carry(self, gray, flow, valid, exclude_prev) -> tuple[np.ndarray, np.ndarray]:
        h, w = gray.shape
        q = self.active_uv
        f = cv2.remap(np.ascontiguousarray(flow, np.float32), q[:, 0].reshape(1, -1), q[:, 1].reshape(1, -1),
                      cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(-1, 2)
        ui = np.clip(np.rint(q[:, 0]).astype(np.int64), 0, w - 1)
        vi = np.clip(np.rint(q[:, 1]).astype(np.int64), 0, h - 1)
        ok = np.ones(len(q), bool) if valid is None else np.asarray(valid, bool)[vi, ui]
        if exclude_prev is not None:
            ok &= ~np.asarray(exclude_prev, bool)[vi, ui]
        c = self.cfg
        p1, good = klt_from_guess(self.kf_gray, gray, q[ok], q[ok] + f[ok], c.klt_window_px, 0, c.klt_max_shift_px, c.border_px)
        return self.active_ids[ok][good], p1[good].astype(np.float32)

    def _spawn(self, kf_id, depth, exclude, carried_uv) -> tuple[np.ndarray, np.ndarray]:
        d = np.asarray(depth, np.float64)
        h, w = d.shape
        s, b = self.cfg.step_for(h, w), self.cfg.border_px
        vv, uu = np.meshgrid(np.arange(b, h - b, s), np.arange(b, w - b, s), indexing="ij")
        vv, uu = vv.ravel(), uu.ravel()
        dz = d[vv, uu]
        ok = np.isfinite(dz) & (dz > 0)
        if exclude is not None:
            ok &= ~np.asarray(exclude, bool)[vv, uu]
        if len(carried_uv):  # one point per grid cell: a carried track's cell spawns nothing
            gh, gw = (h - 1) // s + 1, (w - 1) // s + 1
            occupied = np.zeros((gh, gw), bool)
            cols = np.clip((carried_uv[:, 0] // s).astype(np.int64), 0, gw - 1)
            rows = np.clip((carried_uv[:, 1] // s).astype(np.int64), 0, gh - 1)
            occupied[rows, cols] = True
            ok &= ~occupied[vv // s, uu // s]
        uv = np.stack([uu[ok], vv[ok]], 1).astype(np.float32)
        ids = np.arange(self._next_id, self._next_id + len(uv), dtype=np.int64)
        self._next_id += len(uv)
        self._anchor_kf.append(np.full(len(uv), kf_id, np.int64))
        self._anchor_depth.append(dz[ok])
        self._observe(ids, kf_id, uv)
        return ids, uv

    def table(self) -> TrackTable:
        cat = lambda xs, dt, shape=(0,): np.concatenate(xs).astype(dt) if xs else np.zeros(shape, dt)  # noqa: E731
        return TrackTable(
            cat(self._obs_track, np.int64), cat(self._obs_kf, np.int64), cat(self._obs_uv, np.float64, (0, 2)),
            cat(self._anchor_kf, np.int64), cat(self._anchor_depth, np.float64),
        )
