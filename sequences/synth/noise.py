"""Band-limited value noise for procedural surface textures, vectorised over points.

Every surface of the synthetic scene is a box face, planar and axis-aligned in its object's own
frame, so a texture is a function of the hit point's two in-plane coordinates (u, v) in metres.
It is evaluated at the 3D hit point of each pixel's ray: no UV maps, and the pattern stays glued to
the surface (to the world for static surfaces, to the body frame for movers).

Aliasing matters for photometric alignment: an octave whose cells are smaller than the pixel's
footprint on the surface becomes per-pixel white noise that changes with every sub-pixel shift of
the view, breaking brightness constancy. Each octave is therefore faded out as its cell size nears
the footprint (full weight at >= 2 footprints, none at <= 1: the "clamping" form of anti-aliasing
for procedural textures). The fade makes a point's colour depend weakly on its distance; between
nearby views (a few cm apart) the difference is far below the sensor noise.
"""

from __future__ import annotations

import numpy as np

_TABLE = 512  # lattice period in cells; each octave and surface reads a different region of it


class ValueNoise:
    """Smoothstep-weighted bilinear interpolation of random values on the integer lattice."""

    def __init__(self, rng: np.random.Generator):
        n = _TABLE
        self._n = n
        table = (rng.random(n * n, dtype=np.float32) * 2.0 - 1.0).astype(np.float32).reshape(n, n)
        # one extra row and column repeating the first: the +1 neighbours need no wrap-around
        self._table = np.pad(table, ((0, 1), (0, 1)), mode="wrap").ravel()

    def __call__(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """u, v (N,) float32 in lattice units -> (N,) float32 in [-1, 1]."""
        n, m, t = self._n + 1, self._n - 1, self._table
        fu, fv = np.floor(u), np.floor(v)
        a, b = u - fu, v - fv
        a = a * a * (3.0 - 2.0 * a)  # C1 across cell borders
        b = b * b * (3.0 - 2.0 * b)
        i00 = (fv.astype(np.int32) & m) * n + (fu.astype(np.int32) & m)
        t00, t01 = np.take(t, i00), np.take(t, i00 + 1)
        i00 += n
        t10, t11 = np.take(t, i00), np.take(t, i00 + 1)
        c0 = t00 + a * (t01 - t00)
        c1 = t10 + a * (t11 - t10)
        return c0 + b * (c1 - c0)

    def cell_value(self, iu: np.ndarray, iv: np.ndarray) -> np.ndarray:
        """A random value in [-1, 1] per integer cell (per plank, per tile)."""
        m = self._n - 1
        return np.take(self._table, (iv.astype(np.int32) & m) * (self._n + 1) + (iu.astype(np.int32) & m))


def octave_weight(cell_m: float, footprint_m: np.ndarray) -> np.ndarray:
    """Anti-aliasing weight of an octave with ``cell_m`` cells at pixel footprints (N,) in metres."""
    return np.clip(np.float32(cell_m) / footprint_m - np.float32(1.0), 0.0, 1.0)


def fbm(
    noise: ValueNoise,
    u: np.ndarray,
    v: np.ndarray,
    footprint_m: np.ndarray,
    cells_m: tuple[float, ...],
    gains: tuple[float, ...],
    offset: tuple[float, float],
    stretch: tuple[float, float] = (1.0, 1.0),
) -> np.ndarray:
    """Sum of band-limited octaves, sum_k gain_k * w_k * noise((u*su, v*sv) / cell_k + offset_k).

    u, v (N,) metres in the surface plane; footprint_m (N,) the pixel footprint on the surface;
    ``stretch`` > 1 on an axis makes features finer along it (wood grain). Octaves faded out at every
    point are skipped: no work on detail that no pixel can show.
    """
    out = np.zeros(len(u), np.float32)
    if len(u) == 0:
        return out
    fp_min = float(footprint_m.min())
    for k, (cell, gain) in enumerate(zip(cells_m, gains)):
        eff_cell = cell / max(stretch)  # the finest feature size of this octave on the surface
        if eff_cell <= fp_min:
            continue
        w = octave_weight(eff_cell, footprint_m)
        su, sv = np.float32(stretch[0] / cell), np.float32(stretch[1] / cell)
        ou = np.float32(offset[0] + 37.17 * (k + 1))
        ov = np.float32(offset[1] + 91.53 * (k + 1))
        some = np.flatnonzero(w > 0)
        if len(some) < 0.6 * len(w):  # a fine octave only near pixels show: evaluate just those
            out[some] += np.float32(gain) * w[some] * noise(u[some] * su + ou, v[some] * sv + ov)
        else:
            out += np.float32(gain) * w * noise(u * su + ou, v * sv + ov)
    return out
