"""Training augmentation: random scale up, random crop back to the training size, horizontal flip —
one transform for the three frames, their pseudo-depth and ground truth — with the exact K; and an
optional colour jitter that is one pointwise colour map for all three frames.

Geometry (pixel centres at integer coordinates, as ``depth.geometry`` pins): a source pixel u of the
cached frame (size Wc x Hc) goes to
    scaled:  u_s = (u + 0.5) * sx - 0.5,  sx = Ws / Wc,  (Ws, Hs) = round(s * (W, H))
    cropped: u_c = u_s - x0               (x0 an integer in [0, Ws - W])
    flipped: u_f = (W - 1) - u_c
which is one affine map A, applied with a single ``cv2.warpAffine`` per image (no intermediate
resized image). K follows exactly: K' = A K. A flip would make fx negative; instead the flipped
snippet is read as the mirror image of a real scene (x -> -x in every camera frame), which is what a
flipped video shows: K' = A K diag(-1, 1, 1), so fx stays positive and cx' = (W - 1) - cx_c. The
three frames are flipped together, so the relative poses are those of the mirrored scene.

Pseudo-depth is warped bilinearly: it is smooth inside surfaces, where most of the normal loss
lives, and nearest-neighbour resampling by a non-integer scale would put steps into every slanted
plane; the price is a one-pixel blend at depth edges. Ground-truth depth and masks are warped with
nearest neighbour (a blended depth across an edge, or between a valid depth and 0 = invalid, would
be wrong).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from training.data.config import AugmentConfig

MIRROR_X = np.diag([-1.0, 1.0, 1.0])


@dataclass(frozen=True)
class JitterParams:
    brightness: float = 1.0
    contrast: float = 1.0
    saturation: float = 1.0
    hue: float = 0.0  # turns of the hue circle


@dataclass(frozen=True)
class AugmentParams:
    scale: float = 1.0  # the scaled image is round(scale * (W, H)) before the crop
    crop_x: int = 0  # top-left of the crop in the scaled image
    crop_y: int = 0
    flip: bool = False
    jitter: JitterParams | None = None


def scaled_size(out_size: tuple[int, int], scale: float) -> tuple[int, int]:
    w, h = out_size
    return max(w, int(round(w * scale))), max(h, int(round(h * scale)))


def sample_params(rng: np.random.Generator, cfg: AugmentConfig, out_size: tuple[int, int]) -> AugmentParams:
    """Draw one augmentation. The number of draws is fixed, so a seed gives the same stream always."""
    u = rng.random(8)
    scale = cfg.scale_min + (cfg.scale_max - cfg.scale_min) * u[0]
    ws, hs = scaled_size(out_size, scale)
    crop_x = min(int(u[1] * (ws - out_size[0] + 1)), ws - out_size[0])
    crop_y = min(int(u[2] * (hs - out_size[1] + 1)), hs - out_size[1])
    flip = bool(u[3] < cfg.hflip_prob)
    jitter = None
    cj = cfg.color_jitter
    if cj.enabled:
        jitter = JitterParams(
            brightness=1.0 + cj.brightness * (2 * u[4] - 1),
            contrast=1.0 + cj.contrast * (2 * u[5] - 1),
            saturation=1.0 + cj.saturation * (2 * u[6] - 1),
            hue=cj.hue * (2 * u[7] - 1),
        )
    return AugmentParams(scale, crop_x, crop_y, flip, jitter)


def affine_matrix(params: AugmentParams, src_size: tuple[int, int], out_size: tuple[int, int]) -> np.ndarray:
    """(2, 3) map from source pixel coordinates to output pixel coordinates (see the module docstring)."""
    ws, hs = scaled_size(out_size, params.scale)
    sx, sy = ws / src_size[0], hs / src_size[1]
    A = np.array(
        [[sx, 0.0, (sx - 1) / 2 - params.crop_x], [0.0, sy, (sy - 1) / 2 - params.crop_y]], dtype=np.float64
    )
    if params.flip:
        A[0] = -A[0]
        A[0, 2] += out_size[0] - 1
    return A


def transform_intrinsics(K: np.ndarray, A: np.ndarray, flip: bool) -> np.ndarray:
    """K of the warped image: A K, read as a mirrored scene when flipped (fx stays positive)."""
    A3 = np.vstack([A, [0.0, 0.0, 1.0]])
    K2 = A3 @ np.asarray(K, dtype=np.float64)
    return K2 @ MIRROR_X if flip else K2


def warp(x: np.ndarray, A: np.ndarray, out_size: tuple[int, int], nearest: bool = False) -> np.ndarray:
    """Resample an image/map (H, W[, C]) with the affine map A to ``out_size`` (W, H)."""
    if x.dtype == np.float16:
        x = x.astype(np.float32)
    flags = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.warpAffine(np.ascontiguousarray(x), A, out_size, flags=flags, borderMode=cv2.BORDER_REPLICATE)


def _grey(x: np.ndarray) -> np.ndarray:
    return x[..., 0] * 0.299 + x[..., 1] * 0.587 + x[..., 2] * 0.114


def apply_color_jitter(images: np.ndarray, jitter: JitterParams | None) -> np.ndarray:
    """(N, H, W, 3) float32 RGB in [0, 1] -> jittered, the same pointwise colour map for every image.

    Brightness, contrast, saturation, hue, in that order. The contrast pivot is the mean grey of the
    first image (the target), shared by all: per-image pivots would change the frames differently
    and break the brightness constancy the photometric loss relies on.
    """
    if jitter is None:
        return images
    x = images * np.float32(jitter.brightness)
    if jitter.contrast != 1.0:
        pivot = np.float32(_grey(np.clip(x[0], 0, 1)).mean())
        x = (x - pivot) * np.float32(jitter.contrast) + pivot
    if jitter.saturation != 1.0:
        g = _grey(x)[..., None]
        x = (x - g) * np.float32(jitter.saturation) + g
    x = np.clip(x, 0.0, 1.0).astype(np.float32, copy=False)
    if jitter.hue != 0.0:
        out = np.empty_like(x)
        for i in range(len(x)):  # a loop over the 3 frames of a snippet, not over pixels
            hsv = cv2.cvtColor(x[i], cv2.COLOR_RGB2HSV)  # float32 input: H in [0, 360)
            hsv[..., 0] = np.mod(hsv[..., 0] + 360.0 * jitter.hue, 360.0)
            out[i] = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
        x = np.clip(out, 0.0, 1.0)
    return x
