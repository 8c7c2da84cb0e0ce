"""Procedural surface textures: multi-scale noise plus structure (planks, tiles, stripes, ...).

A texture maps in-plane coordinates (u, v) in metres of a hit point (see ``noise``) to an RGB albedo
in [0, 1]. Detail spans ~1 cm to ~50 cm so that direct photometric alignment finds gradients at
320x240 from a few metres; structure edges (plank gaps, grout, checks) are anti-aliased against the
pixel footprint like the noise octaves.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import numpy as np

from sequences.synth.noise import ValueNoise, fbm

KINDS = ("planks", "tiles", "stripes", "marble", "speckle", "checks")

# multi-scale detail shared by every texture: cell sizes (m) and gains, roughly flat over scales
DETAIL_CELLS = (0.008, 0.016, 0.032, 0.064, 0.128, 0.256, 0.512)
DETAIL_GAINS = (0.30, 0.38, 0.42, 0.42, 0.40, 0.36, 0.32)


@dataclass
class Texture:
    kind: str  # one of KINDS
    color_a: np.ndarray  # (3,) albedo of the pattern's first colour, [0, 1]
    color_b: np.ndarray  # (3,) second colour (grout, gaps, alternate stripes)
    scale: float  # pattern size: plank width, tile size, stripe period, check size (m)
    detail: float  # contrast of the multi-scale brightness noise
    offset: tuple[float, float]  # where in the noise lattice this texture reads


def _hsv(h: float, s: float, v: float) -> np.ndarray:
    return np.asarray(colorsys.hsv_to_rgb(h % 1.0, s, v), np.float32)


# hue, saturation, value ranges and pattern sizes per use
_PALETTES = {
    "wood": ((0.05, 0.11), (0.35, 0.7), (0.35, 0.75), (0.08, 0.2)),
    "wall": ((0.0, 1.0), (0.05, 0.35), (0.55, 0.85), (0.06, 0.3)),
    "floor": ((0.0, 1.0), (0.05, 0.4), (0.35, 0.75), (0.15, 0.45)),
    "fabric": ((0.0, 1.0), (0.35, 0.9), (0.3, 0.85), (0.03, 0.12)),
    "skin": ((0.04, 0.09), (0.3, 0.55), (0.45, 0.8), (0.02, 0.05)),
    "paper": ((0.0, 1.0), (0.0, 0.6), (0.4, 0.9), (0.02, 0.08)),
    "any": ((0.0, 1.0), (0.1, 0.8), (0.3, 0.85), (0.05, 0.3)),
}


def random_texture(rng: np.random.Generator, kind: str, palette: str = "any") -> Texture:
    """A texture of ``kind`` with colours and sizes drawn from the named palette."""
    if kind not in KINDS:
        raise ValueError(f"unknown texture kind {kind!r} (known: {', '.join(KINDS)})")
    (h0, h1), (s0, s1), (v0, v1), (sc0, sc1) = _PALETTES[palette]
    h, s, v = rng.uniform(h0, h1), rng.uniform(s0, s1), rng.uniform(v0, v1)
    a = _hsv(h, s, v)
    # the second colour contrasts in value (and a little in hue) so structure edges carry gradient
    dv = rng.uniform(0.25, 0.45) * (1 if v < 0.55 else -1)
    b = _hsv(h + rng.uniform(-0.08, 0.08), min(1.0, s * rng.uniform(0.7, 1.3)), float(np.clip(v + dv, 0.08, 0.9)))
    return Texture(
        kind=kind,
        color_a=a,
        color_b=b,
        scale=float(rng.uniform(sc0, sc1)),
        detail=float(rng.uniform(0.45, 0.7)),
        offset=(float(rng.uniform(0, 512)), float(rng.uniform(0, 512))),
    )


def _line_coverage(x: np.ndarray, period: float, half_width: float, fp: np.ndarray) -> np.ndarray:
    """Anti-aliased coverage (0..1) of lines of ``half_width`` at multiples of ``period`` along x."""
    f = x * np.float32(1.0 / period)
    d = np.abs(f - np.round(f)) * np.float32(period)  # distance to the nearest line, metres
    return np.clip((np.float32(half_width) - d) / fp + np.float32(0.5), 0.0, 1.0)


def _pattern_weight(period: float, fp: np.ndarray) -> np.ndarray:
    """Contrast left to a periodic pattern at pixel footprints fp: full while a period spans >= 4
    pixels, none at <= 2 (beyond Nyquist it would alias)."""
    return np.clip(np.float32(period / 2) / fp - np.float32(1.0), 0.0, 1.0)


def _square_wave(x: np.ndarray, period: float, fp: np.ndarray) -> np.ndarray:
    """Anti-aliased square wave in [0, 1] of the given period (its mean, 0.5, where it would alias)."""
    f = x * np.float32(1.0 / period)
    tri = np.abs(2.0 * (f - np.floor(f)) - 1.0)  # 1 at the period start, 0 at its middle
    sq = np.clip((tri - np.float32(0.5)) * np.float32(period / 2) / fp + np.float32(0.5), 0.0, 1.0)
    w = _pattern_weight(period, fp)
    return np.float32(0.5) + w * (sq - np.float32(0.5))


def evaluate_texture(tex: Texture, noise: ValueNoise, u: np.ndarray, v: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """Albedo (N, 3) float32 at in-plane coordinates u, v (N,) metres with pixel footprints fp (N,)."""
    s = tex.scale
    ou, ov = tex.offset
    if tex.kind == "planks":
        row = np.floor(v / np.float32(s))
        shift = noise.cell_value(row, row * 0 + 7) * np.float32(3.0)  # staggered plank ends
        length = 6.0 * s
        col = np.floor((u + shift) / np.float32(length))
        t = 0.5 + 0.35 * noise.cell_value(col + ou, row + ov)
        grain = fbm(noise, u, v, fp, (0.4, 0.2, 0.1), (0.5, 0.4, 0.3), (ou + 3, ov), stretch=(1.0, 14.0))
        t = t + 0.45 * grain
        line = np.maximum(_line_coverage(v, s, 0.003, fp), _line_coverage(u + shift, length, 0.003, fp))
        t = t * (1 - line) + line * 1.0  # gaps take colour b
    elif tex.kind == "tiles":
        iu, iv = np.floor(u / np.float32(s)), np.floor(v / np.float32(s))
        t = 0.25 + 0.2 * noise.cell_value(iu + ou, iv + ov)
        grout = np.maximum(_line_coverage(u, s, 0.004, fp), _line_coverage(v, s, 0.004, fp))
        t = t * (1 - grout) + grout
    elif tex.kind == "stripes":
        wobble = fbm(noise, u, v, fp, (0.5, 0.25), (0.4, 0.2), (ou + 5, ov))
        t = 0.15 + 0.7 * _square_wave(u + np.float32(0.05) * wobble, s, fp)
    elif tex.kind == "marble":
        turb = fbm(noise, u, v, fp, (0.6, 0.3, 0.15, 0.075), (1.0, 0.5, 0.25, 0.12), (ou + 9, ov))
        t = 0.5 + 0.5 * _pattern_weight(s, fp) * np.sin((u + 0.6 * v) * np.float32(2 * np.pi / s) + 3.0 * turb)
    elif tex.kind == "speckle":
        mid = fbm(noise, u, v, fp, (0.2, 0.1, 0.05, 0.025), (0.6, 0.5, 0.5, 0.5), (ou + 11, ov))
        t = np.clip(0.5 + 1.3 * mid, 0.0, 1.0)
    elif tex.kind == "checks":
        cu, cv = _square_wave(u, 2 * s, fp), _square_wave(v, 2 * s, fp)
        t = 0.1 + 0.8 * (cu * cv + (1 - cu) * (1 - cv))
    else:  # guarded by random_texture; kept for hand-made Texture objects
        raise ValueError(f"unknown texture kind {tex.kind!r}")
    t = np.clip(t, 0.0, 1.0).astype(np.float32)[:, None]
    detail = fbm(noise, u, v, fp, DETAIL_CELLS, DETAIL_GAINS, (ou, ov))
    bright = np.clip(1.0 + np.float32(tex.detail) * detail, 0.3, 1.7)[:, None]
    rgb = (tex.color_a[None] * (1 - t) + tex.color_b[None] * t) * bright
    return np.clip(rgb, 0.0, 1.0).astype(np.float32)
