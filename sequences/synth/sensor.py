"""A structured-light depth sensor (Kinect v1 / PrimeSense class) applied to the exact ray-cast depth.

What such a sensor does to the depth of a surface at distance z, seen at incidence angle theta
(between the viewing ray and the surface normal), and what is simulated here (``depth_model:
sensor``; ``exact`` keeps the ray-cast depth as it is):

1. axial noise growing with the square of the distance, and towards grazing angles (Nguyen, Izadi
   & Lovell 2012, "Modeling Kinect sensor noise", fitted on a Kinect v1):
   sigma(z, theta) = a + b (z - z0)^2 + c / sqrt(z) * theta^2 / (pi/2 - theta)^2;
2. disparity quantisation: depth comes from a disparity d = f b / z measured in steps of 1/8
   pixel, so the depth steps grow as z^2 (about 3 mm at 1 m, 26 mm at 3 m);
3. holes where the projector's pattern does not reach: the shadow a nearer surface casts, as seen
   from the projector ``baseline`` metres beside the camera, on the surface behind it (one side of
   every foreground object);
4. holes at depth discontinuities (mixed pixels the sensor drops), with a probability;
5. holes on grazing surfaces: always beyond ``max_incidence_deg``, increasingly often from
   ``grazing_start_deg``;
6. the working range: nothing nearer than ``range[0]`` or farther than ``range[1]``.

Vectorised over the image (the projector shadow is a running minimum along each row); the noise
comes from the generator's own random stream, so a sequence stays deterministic for its seed.
"""

from __future__ import annotations

import cv2
import numpy as np

from sequences.synth.config import SynthConfig


def noise_std(z: np.ndarray, cos_incidence: np.ndarray, cfg: SynthConfig) -> np.ndarray:
    """The axial noise sigma(z, theta) in metres (model 1 of the module docstring)."""
    z = np.asarray(z, np.float64)
    theta = np.arccos(np.clip(np.asarray(cos_incidence, np.float64), 0.0, 1.0))
    theta = np.minimum(theta, np.deg2rad(89.0))  # beyond max_incidence_deg the pixel is a hole anyway
    angle = cfg.depth_noise_angle / np.sqrt(np.maximum(z, 1e-3)) * theta**2 / (np.pi / 2 - theta) ** 2
    return cfg.depth_noise_base + cfg.depth_noise_quadratic * (z - cfg.depth_noise_z0) ** 2 + angle


def quantisation_step(z: np.ndarray, cfg: SynthConfig) -> np.ndarray:
    """Depth step (metres) of one disparity step at depth z: q z^2 / (f b)."""
    return cfg.depth_disparity_step * np.asarray(z, np.float64) ** 2 / cfg.depth_disparity_fb


def quantise_disparity(z: np.ndarray, cfg: SynthConfig) -> np.ndarray:
    """z (> 0) rounded to the nearest representable disparity (model 2)."""
    d = cfg.depth_disparity_fb / z
    q = cfg.depth_disparity_step
    return cfg.depth_disparity_fb / np.maximum(np.rint(d / q) * q, q)


def projector_shadow(depth: np.ndarray, fx: float, baseline_m: float) -> np.ndarray:
    """Pixels (H, W) the projector, ``baseline_m`` to the camera's +x (negative: -x), cannot light.

    A surface point at pixel u with disparity s = fx b / z lands at projector column u - s. It is in
    a nearer surface's shadow when a pixel on the projector's side maps to the same or a smaller
    projector column (the ordering of the projector's rays is broken only by an occluder).
    """
    h, w = depth.shape
    valid = depth > 0
    s = np.where(valid, fx * abs(baseline_m) / np.where(valid, depth, 1.0), 0.0)
    u = np.arange(w, dtype=np.float64)[None, :]
    if baseline_m < 0:  # mirror: the projector on the -x side
        s, valid = s[:, ::-1], valid[:, ::-1]
    up = np.where(valid, u - s, np.inf)
    # min over the pixels strictly to the right (the projector's side) of each pixel
    suffix = np.minimum.accumulate(up[:, ::-1], axis=1)[:, ::-1]
    right = np.concatenate([suffix[:, 1:], np.full((h, 1), np.inf)], axis=1)
    shadow = valid & (right < up - 1e-9)
    return shadow[:, ::-1] if baseline_m < 0 else shadow


def depth_edges(depth: np.ndarray, jump: float) -> np.ndarray:
    """Pixels (H, W) next to a depth discontinuity: a 4-neighbour whose depth differs by more than
    ``jump`` x the nearer depth, or a neighbour without depth."""
    d = np.asarray(depth, np.float64)
    edge = np.zeros(d.shape, bool)
    for a, b in (((slice(None), slice(1, None)), (slice(None), slice(None, -1))),
                 ((slice(1, None), slice(None)), (slice(None, -1), slice(None)))):
        da, db = d[a], d[b]
        near = np.minimum(da, db)
        e = (np.abs(da - db) > jump * np.where(near > 0, near, 1.0)) | ((da > 0) != (db > 0))
        edge[a] |= e
        edge[b] |= e
    return edge & (d > 0)


def simulate_sensor_depth(
    depth: np.ndarray, cos_incidence: np.ndarray, K: np.ndarray, rng: np.random.Generator, cfg: SynthConfig
) -> np.ndarray:
    """The sensor's depth (H, W) float32 metres, 0 = hole, from the exact z-depth (0 = no surface)
    and the cosine of the incidence angle per pixel (module docstring). ``depth_model: exact``
    returns the input unchanged."""
    depth = np.asarray(depth, np.float32)
    if cfg.depth_model == "exact":
        return depth.copy()
    h, w = depth.shape
    valid = depth > 0
    z = depth.astype(np.float64)
    cos = np.asarray(cos_incidence, np.float64)
    # random draws first, the same for every frame of this size: the stream stays aligned frame to frame
    gauss = rng.standard_normal((h, w))
    u_edge, u_graze = rng.random((2, h, w))

    z_noisy = z + gauss * noise_std(z, cos, cfg)
    out = np.where(valid, quantise_disparity(np.maximum(z_noisy, 1e-3), cfg), 0.0)

    holes = ~valid
    if cfg.depth_baseline_m != 0:
        holes |= projector_shadow(depth, float(K[0, 0]), cfg.depth_baseline_m)
    if cfg.depth_edge_dropout > 0:
        band = cv2.dilate(depth_edges(depth, cfg.depth_edge_jump).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        holes |= band & (u_edge < cfg.depth_edge_dropout)
    theta = np.degrees(np.arccos(np.clip(cos, 0.0, 1.0)))
    ramp = np.clip((theta - cfg.depth_grazing_start_deg) / max(cfg.depth_max_incidence_deg - cfg.depth_grazing_start_deg, 1e-6), 0, 1)
    holes |= (theta >= cfg.depth_max_incidence_deg) | (u_graze < ramp**2)
    holes |= (out < cfg.depth_range_m[0]) | (out > cfg.depth_range_m[1])
    return np.where(holes, 0.0, out).astype(np.float32)
