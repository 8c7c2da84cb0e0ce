"""Hand-held camera and walking movers: smooth trajectories sampled at the frame times.

Camera: it stands off-centre on the free floor and looks across the room, roughly at its centre.
Position = that point + a sum of low-frequency sinusoids (bounded to the free floor by construction)
+ a small high-frequency shake; orientation = yaw/pitch/roll, each a sum of slow sinusoids (yaw can
also drift, ``camera_yaw_drift_deg_s``), plus shake. The angular-speed
bound is enforced analytically: the angular speed of a product of rotations is at most the sum of
the factors' rates, and each factor's rate is at most the sum of its sinusoids' 2*pi*f*A.

Movers: a polyline through waypoints on the free floor, most of them placed inside the camera's
view at about the time the mover reaches them, walked at about ``mover_speed`` and smoothed in
time so that corners are rounded (see ``_walk``). Smoothing is a convex combination of points on the
convex free floor, so movers never enter the furniture band; legs that would come too close to the
camera or to another mover are redrawn.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from sequences.synth.config import SynthConfig
from sequences.synth.scene import MoverModel, StaticScene

# camera axes (x right, y down, z forward) in world coordinates (z up) at yaw = pitch = roll = 0
_R_WORLD_CAM0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def frame_times(cfg: SynthConfig) -> np.ndarray:
    """Timestamps (N,) of the frames, seconds."""
    return cfg.start_time + np.arange(cfg.frames) / cfg.fps


@dataclass
class _Sines:
    """sum_k amp_k sin(2 pi freq_k t + phase_k), per output column."""

    amp: np.ndarray  # (K, D)
    freq: np.ndarray  # (K, D) Hz
    phase: np.ndarray  # (K, D)

    @classmethod
    def draw(cls, rng, k: int, d: int, amp, freq) -> "_Sines":
        return cls(rng.uniform(*amp, (k, d)), rng.uniform(*freq, (k, d)), rng.uniform(0, 2 * np.pi, (k, d)))

    def __call__(self, t: np.ndarray) -> np.ndarray:
        arg = 2 * np.pi * self.freq[None] * t[:, None, None] + self.phase[None]
        return (self.amp[None] * np.sin(arg)).sum(1)

    def rate_bound(self) -> np.ndarray:
        """Upper bound of |d/dt| per column."""
        return (2 * np.pi * np.abs(self.freq * self.amp)).sum(0)


def _rot_z(a: np.ndarray) -> np.ndarray:
    return Rotation.from_euler("z", np.asarray(a, np.float64).reshape(-1, 1)).as_matrix()


def camera_trajectory(cfg: SynthConfig, rng: np.random.Generator) -> np.ndarray:
    """(N, 4, 4) T_world_cam of a hand-held camera inside the room's free floor."""
    t = np.arange(cfg.frames) / cfg.fps
    X, Y = cfg.room_size[0] / 2, cfg.room_size[1] / 2
    margin = cfg.furniture_band + cfg.camera_clearance
    lo, hi = np.array([-X + margin, -Y + margin]), np.array([X - margin, Y - margin])
    # stand off-centre and look across the room (its centre, roughly): most of the free floor lies
    # in front of the camera, where the movers walk
    side = rng.uniform(0, 2 * np.pi)
    reach = np.minimum((hi - lo) / 2 * 0.9, cfg.camera_reach)
    centre = np.clip(rng.uniform(0.8, 1.4) * np.array([np.cos(side), np.sin(side)]), lo + reach, hi - reach)
    reach_xy = np.minimum(np.minimum(centre - lo, hi - centre) * 0.9, cfg.camera_reach)  # stays inside [lo, hi]
    h0, h1 = cfg.camera_height
    centre_z, reach_z = (h0 + h1) / 2, (h1 - h0) / 2

    pos = _Sines.draw(rng, 3, 3, (0.3, 1.0), (0.02, 0.1))
    pos.amp *= np.append(reach_xy, reach_z) / pos.amp.sum(0)  # sum of |amplitudes| = reach
    # set the mean speed by the frequencies (the amplitudes already fill the space)
    t_eval = np.arange(0, 120, 0.1)
    arg = 2 * np.pi * pos.freq[None] * t_eval[:, None, None] + pos.phase[None]
    vel = (pos.amp * 2 * np.pi * pos.freq)[None] * np.cos(arg)
    mean_speed = np.linalg.norm(vel.sum(1), axis=1).mean()
    if cfg.camera_speed == 0:
        pos.amp[:] = 0
    else:
        pos.freq *= np.clip(cfg.camera_speed / mean_speed, 0.2, 5.0)
    shake_pos = _Sines.draw(rng, 3, 3, (0.5 * cfg.camera_shake_m, cfg.camera_shake_m), (1.5, 4.0))
    shake_pos.amp /= 3
    shake_rot = _Sines.draw(rng, 3, 3, (0.5, 1.0), (1.5, 4.0))
    shake_rot.amp *= np.deg2rad(cfg.camera_shake_deg) / 3

    yaw0 = np.arctan2(-centre[1], -centre[0]) + np.deg2rad(rng.uniform(-20, 20))
    drift = np.deg2rad(cfg.camera_yaw_drift_deg_s) * rng.choice([-1, 1])
    yaw = _Sines.draw(rng, 2, 1, np.deg2rad((12, 30)), (0.02, 0.07))
    pitch = _Sines.draw(rng, 1, 1, np.deg2rad((0.6, 1.0)) * cfg.camera_pitch_amp_deg, (0.03, 0.1))
    roll = _Sines.draw(rng, 1, 1, np.deg2rad((0.6, 1.0)) * cfg.camera_roll_amp_deg, (0.03, 0.12))
    budget = 0.9 * np.deg2rad(cfg.camera_max_rotation_deg_s) - shake_rot.rate_bound().sum()
    slow = abs(drift) + yaw.rate_bound().sum() + pitch.rate_bound().sum() + roll.rate_bound().sum()
    if slow > budget:
        f = max(budget, 0.0) / slow
        drift *= f
        for s in (yaw, pitch, roll):
            s.amp *= f

    T = np.tile(np.eye(4), (len(t), 1, 1))
    T[:, :3, 3] = np.append(centre, centre_z) + pos(t) + shake_pos(t)
    R_yaw = _rot_z(yaw0 + drift * t + yaw(t)[:, 0])
    R_pitch = Rotation.from_euler("x", np.deg2rad(cfg.camera_pitch_deg) + pitch(t)).as_matrix()
    R_roll = Rotation.from_euler("z", roll(t)).as_matrix()
    R_shake = Rotation.from_rotvec(shake_rot(t)).as_matrix()
    T[:, :3, :3] = R_yaw @ _R_WORLD_CAM0 @ R_pitch @ R_roll @ R_shake
    return T


_SMOOTH_S = 0.3  # Gaussian smoothing of the walked polyline, seconds: rounds the corners
_MAX_SPEED = 1.2  # legs are walked at (0.8 .. 1.2) x mover_speed
_GAP = 0.1  # movers pass each other at least this far apart (m, between their bounding circles)
# extra clearance legs keep for the smoothing, which moves a point off the polyline by at most
# max speed x mean |lag| = v sigma sqrt(2 / pi) (0.29 m at 1 m/s), far less except at sharp turns;
# the smoothed path is checked again, exactly
_SMOOTH_MARGIN = 0.2


def _walk(cfg, rng, lo, hi, radius, cam_xy, cam_fwd, half_fov, others, in_view_share, smooth_s) -> np.ndarray | None:
    """One mover's floor positions (N, 2), or None when no clear route was found.

    A polyline through waypoints, walked at ~``mover_speed`` and built one leg at a time: a leg is
    kept only if, over its frames, it stays ``mover_camera_clearance`` (+ a margin for the
    smoothing) from the camera and clear of the earlier movers; otherwise it is redrawn. When no leg
    passes, the mover waits a moment; when it cannot even wait (the camera is coming), its last leg
    is taken back and another one drawn. Most waypoints lie inside the camera's view at about the
    time they are reached. The polyline is then smoothed in time (a convex combination of its points,
    so it stays on the convex free floor) and checked again exactly.
    """
    n = len(cam_xy)
    pad = int(np.ceil(3 * smooth_s * cfg.fps))
    horizon = (n - 1 + pad) / cfg.fps

    def in_view(j):
        for _ in range(30):
            r = rng.uniform(1.6, 3.5)
            beta = rng.uniform(-0.75, 0.75) * half_fov
            c, s = np.cos(beta), np.sin(beta)
            f = cam_fwd[j]
            p = cam_xy[j] + r * np.array([c * f[0] - s * f[1], s * f[0] + c * f[1]])
            if np.all(p >= lo) and np.all(p <= hi):
                return p
        return None

    def toward_view(j, prev):
        # walk around the camera toward where it looks (a straight leg through the view would pass
        # too close to the camera)
        rel = prev - cam_xy[j]
        now = np.arctan2(rel[1], rel[0])
        diff = (np.arctan2(cam_fwd[j][1], cam_fwd[j][0]) - now + np.pi) % (2 * np.pi) - np.pi
        bearing = now + np.clip(diff, -1.2, 1.2) + rng.normal(0, 0.2)
        p = cam_xy[j] + rng.uniform(1.6, 3.0) * np.array([np.cos(bearing), np.sin(bearing)])
        return p if np.all(p >= lo) and np.all(p <= hi) else None

    def clear(p, q, t0, t1, margin):
        frames = np.arange(max(int(np.ceil(t0 * cfg.fps)), 0), min(int(np.floor(t1 * cfg.fps)), n - 1) + 1)
        if len(frames) == 0:
            return True
        w = ((frames / cfg.fps - t0) / max(t1 - t0, 1e-9))[:, None]
        xy = p + w * (q - p)
        if np.linalg.norm(xy - cam_xy[frames], axis=1).min() < cfg.mover_camera_clearance + margin:
            return False
        return all(np.linalg.norm(xy - oxy[frames], axis=1).min() >= radius + orad + _GAP + margin for oxy, orad in others)

    margin = _SMOOTH_MARGIN
    times, points = [], []
    for _ in range(200):  # the start: in view if possible, clear of everything at t = 0
        p = in_view(0) if rng.random() < max(in_view_share, 0.5) else None
        p = rng.uniform(lo, hi) if p is None else p
        if clear(p, p, 0.0, 0.0, margin):
            times, points = [0.0], [p]
            break
    if not points:
        return None
    budget = 3000 + 100 * horizon  # candidate legs to try before giving up (a crowded floor)
    tried = 0
    while times[-1] <= horizon:
        t, prev = times[-1], points[-1]
        j = min(int(round((t + 2.0) * cfg.fps)), n - 1)  # where the camera looks in ~2 s
        found = None
        for k in range(100):
            # after many misses the view is crowded: look anywhere on the floor instead
            wants_view = rng.random() < in_view_share
            p = in_view(j) if k < 40 and wants_view else None
            p = toward_view(j, prev) if p is None and wants_view else p
            p = rng.uniform(lo, hi) if p is None else p
            leg = np.linalg.norm(p - prev)
            tried += 1
            if not 0.8 <= leg <= 3.5:
                continue
            t_next = t + leg / (cfg.mover_speed * rng.uniform(0.8, _MAX_SPEED))
            if clear(prev, p, t, t_next, margin):
                found = (p, t_next)
                break
        if found is None and clear(prev, prev, t, t + 0.5, margin):
            found = (prev, t + 0.5)  # wait a moment
        if found is None:
            # cornered (the camera is coming): take back the last leg and walk elsewhere
            if len(points) < 2 or tried > budget:
                return None
            times.pop()
            points.pop()
            continue
        points.append(found[0])
        times.append(found[1])
    times, points = np.asarray(times), np.asarray(points)
    t_frames = np.arange(n + pad) / cfg.fps
    poly = np.stack([np.interp(t_frames, times, points[:, k]) for k in range(2)], 1)
    xy = gaussian_filter1d(poly, smooth_s * cfg.fps, axis=0, mode="nearest")[:n]
    if np.linalg.norm(xy - cam_xy, axis=1).min() < cfg.mover_camera_clearance:
        return None
    if any(np.linalg.norm(xy - oxy, axis=1).min() < radius + orad + _GAP for oxy, orad in others):
        return None
    return xy


def _headings(xy: np.ndarray, fps: float) -> np.ndarray:
    """Yaw (N,) facing the walking direction, smoothed over ~0.25 s so turns are gradual."""
    vel = np.gradient(xy, axis=0) * fps if len(xy) > 1 else np.zeros_like(xy)
    vel = gaussian_filter1d(vel, sigma=max(0.25 * fps, 1.0), axis=0, mode="nearest")
    yaw = np.arctan2(vel[:, 1], vel[:, 0])
    still = np.linalg.norm(vel, axis=1) < 1e-3
    for i in np.flatnonzero(still):  # standing still: keep the last heading (a loop over frames)
        yaw[i] = yaw[i - 1] if i > 0 else 0.0
    return yaw


def mover_trajectories(
    cfg: SynthConfig,
    rng: np.random.Generator,
    scene: StaticScene,
    movers: list[MoverModel],
    T_world_cam: np.ndarray,
) -> list[np.ndarray]:
    """Per mover (N, 4, 4) T_world_mover: walking on the free floor, across the camera's view, clear
    of the camera (``mover_camera_clearance``, horizontally) and of each other (later movers avoid earlier ones)."""
    cam_xy = T_world_cam[:, :2, 3]
    fwd = T_world_cam[:, :2, 2]
    cam_fwd = fwd / np.maximum(np.linalg.norm(fwd, axis=1, keepdims=True), 1e-9)
    half_fov = np.deg2rad(cfg.fov_deg) / 2
    for _round in range(3):  # if a late mover cannot be routed, re-route them all
        placed = _route_all(cfg, rng, scene, movers, cam_xy, cam_fwd, half_fov)
        if placed is not None:
            break
    else:
        raise ValueError(
            f"synth: could not route {len(movers)} movers clear of the camera and of each other in a "
            f"{cfg.room_size[0]}x{cfg.room_size[1]} m room; use fewer movers or a larger room_size"
        )
    out = []
    for xy, _r in placed:
        T = np.tile(np.eye(4), (len(xy), 1, 1))
        T[:, :3, :3] = _rot_z(_headings(xy, cfg.fps))
        T[:, :2, 3] = xy
        out.append(T)
    return out


def _route_all(cfg, rng, scene, movers, cam_xy, cam_fwd, half_fov) -> list | None:
    """(floor path (N, 2), radius) per mover, each avoiding the ones before; None if one is stuck."""
    placed: list[tuple[np.ndarray, float]] = []
    for model in movers:
        r = model.radius
        lo, hi = scene.free_min + r + 0.05, scene.free_max - r - 0.05
        xy = None
        for attempt in range(12):
            # a crowded floor: later attempts let the mover roam more instead of seeking the view,
            # and round its corners less (the smoothed path strays less from the checked polyline)
            share = cfg.mover_in_view * (1.0, 0.5, 0.0)[attempt // 4]
            smooth_s = _SMOOTH_S * (1.0, 0.7, 0.5)[attempt // 4]
            xy = _walk(cfg, rng, lo, hi, r, cam_xy, cam_fwd, half_fov, placed, share, smooth_s)
            if xy is not None:
                break
        if xy is None:
            return None
        placed.append((xy, r))
    return placed
