"""The synthetic room: textured static surfaces (room, furniture) and people-sized movers.

Every surface is a box (or a single quad), axis-aligned in its object's frame: textures then use
the two in-plane coordinates of the hit point (see ``noise``). World frame: z up, floor at z = 0,
the room centred on the origin. The furniture stands in a band along the walls; the floor inside
the band (``StaticScene.free_min``/``free_max``) is kept free for the camera and the movers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sequences.synth.config import SynthConfig
from sequences.synth.noise import ValueNoise
from sequences.synth.textures import Texture, random_texture

# the 12 triangles of a unit box with corners indexed by the bits (x, y, z), outward winding
_BOX_CORNERS = np.array([[(i >> 0) & 1, (i >> 1) & 1, (i >> 2) & 1] for i in range(8)], np.float32)
_BOX_TRIANGLES = np.array(
    [
        [0, 2, 3], [0, 3, 1],  # z = 0
        [4, 5, 7], [4, 7, 6],  # z = 1
        [0, 1, 5], [0, 5, 4],  # y = 0
        [2, 6, 7], [2, 7, 3],  # y = 1
        [0, 4, 6], [0, 6, 2],  # x = 0
        [1, 3, 7], [1, 7, 5],  # x = 1
    ],
    np.int32,
)


def box_mesh(size, centre) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (8, 3) and triangles (12, 3) of an axis-aligned box of ``size`` around ``centre``."""
    size = np.asarray(size, np.float32)
    return ((_BOX_CORNERS - 0.5) * size + np.asarray(centre, np.float32)).astype(np.float32), _BOX_TRIANGLES.copy()


def quad_mesh(corners) -> tuple[np.ndarray, np.ndarray]:
    """Two triangles spanning 4 corners given in order around the quad."""
    return np.asarray(corners, np.float32), np.array([[0, 1, 2], [0, 2, 3]], np.int32)


def pose_xy_yaw(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """T_world_obj: a rotation about the world z axis by ``yaw`` then a translation."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [x, y, z]
    return T


@dataclass
class Surface:
    """One textured piece: a box or quad, in the frame of the object it belongs to."""

    name: str
    vertices: np.ndarray  # (V, 3) float32, object frame
    triangles: np.ndarray  # (T, 3) int32
    texture: int  # index into the owner's ``textures``
    tint: np.ndarray = field(default_factory=lambda: np.ones(3, np.float32))  # per-surface colour factor
    T_world_obj: np.ndarray = field(default_factory=lambda: np.eye(4))  # static surfaces: placement

    def world_vertices(self) -> np.ndarray:
        R, t = self.T_world_obj[:3, :3], self.T_world_obj[:3, 3]
        return (self.vertices.astype(np.float64) @ R.T + t).astype(np.float32)


@dataclass
class StaticScene:
    surfaces: list[Surface]
    textures: list[Texture]
    room_size: tuple[float, float, float]
    free_min: np.ndarray  # (2,) xy corner of the furniture-free floor
    free_max: np.ndarray  # (2,)
    footprints: list[tuple[str, np.ndarray, np.ndarray, float]]  # (name, xy min, xy max, height) per piece
    noise: ValueNoise  # the lattice every texture (movers' too) reads from

    def mesh(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The whole static scene in the world frame: vertices (V, 3), triangles (T, 3), colours (V, 3)."""
        verts, tris, cols, n = [], [], [], 0
        for s in self.surfaces:
            verts.append(s.world_vertices())
            tris.append(s.triangles + n)
            tex = self.textures[s.texture]
            col = np.clip(0.5 * (tex.color_a + tex.color_b) * s.tint, 0, 1)
            cols.append(np.tile(col, (len(s.vertices), 1)))
            n += len(s.vertices)
        return np.concatenate(verts), np.concatenate(tris), np.concatenate(cols).astype(np.float32)


@dataclass
class MoverModel:
    """A people-sized compound of boxes in its body frame: origin on the floor at its centre, x forward
    (walking direction), y left, z up."""

    surfaces: list[Surface]
    textures: list[Texture]
    size: tuple[float, float, float]  # width (y), depth (x), height (z)

    @property
    def radius(self) -> float:
        """Horizontal radius of the body, whatever its heading."""
        return float(np.hypot(self.size[0] / 2, self.size[1] / 2))

    def body_vertices(self) -> np.ndarray:
        return np.concatenate([s.vertices for s in self.surfaces])


class _Builder:
    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.surfaces: list[Surface] = []
        self.textures: list[Texture] = []

    def texture(self, kind: str, palette: str) -> int:
        self.textures.append(random_texture(self.rng, kind, palette))
        return len(self.textures) - 1

    def add(self, name, mesh, texture, T_world_obj=None, tint=None):
        v, t = mesh
        self.surfaces.append(
            Surface(
                name,
                v,
                t,
                texture,
                np.ones(3, np.float32) if tint is None else np.asarray(tint, np.float32),
                np.eye(4) if T_world_obj is None else T_world_obj,
            )
        )


def _room(b: _Builder, cfg: SynthConfig) -> None:
    rng = b.rng
    X, Y, Z = cfg.room_size[0] / 2, cfg.room_size[1] / 2, cfg.room_size[2]
    floor = b.texture(str(rng.choice(["planks", "tiles", "speckle"])), "floor")
    b.add("floor", quad_mesh([(-X, -Y, 0), (X, -Y, 0), (X, Y, 0), (-X, Y, 0)]), floor)
    b.add("ceiling", quad_mesh([(-X, -Y, Z), (-X, Y, Z), (X, Y, Z), (X, -Y, Z)]), b.texture("speckle", "wall"))
    walls = {
        "wall_-x": [(-X, -Y, 0), (-X, Y, 0), (-X, Y, Z), (-X, -Y, Z)],
        "wall_+x": [(X, -Y, 0), (X, -Y, Z), (X, Y, Z), (X, Y, 0)],
        "wall_-y": [(-X, -Y, 0), (-X, -Y, Z), (X, -Y, Z), (X, -Y, 0)],
        "wall_+y": [(-X, Y, 0), (X, Y, 0), (X, Y, Z), (-X, Y, Z)],
    }
    for name, corners in walls.items():
        kind = str(rng.choice(["stripes", "speckle", "marble", "tiles"], p=[0.35, 0.3, 0.2, 0.15]))
        b.add(name, quad_mesh(corners), b.texture(kind, "wall"))


# pieces of furniture in their own frame: origin at the floor under the middle of their back edge,
# x along the wall, y into the room, z up. Each returns (width along the wall, depth, height).
def _table(b: _Builder, T, wood: int) -> None:
    w, d, h, top, leg = 1.2, 0.7, 0.74, 0.04, 0.05
    b.add("table_top", box_mesh((w, d, top), (0, d / 2, h - top / 2)), wood, T)
    for sx in (-1, 1):
        for sy in (0, 1):
            c = (sx * (w / 2 - leg), leg + sy * (d - 2 * leg), (h - top) / 2)
            b.add("table_leg", box_mesh((leg, leg, h - top), c), wood, T)
    rng = b.rng
    item = b.texture(str(rng.choice(["checks", "marble", "stripes"])), "any")
    for k in range(2):  # a couple of objects on the table top
        sz = rng.uniform(0.12, 0.3, 3)
        c = (rng.uniform(-w / 2 + 0.2, w / 2 - 0.2), rng.uniform(0.2, d - 0.2), h + sz[2] / 2)
        b.add("table_item", box_mesh(sz, c), item, T, tint=rng.uniform(0.6, 1.4, 3))


def _shelves(b: _Builder, T, wood: int) -> None:
    rng = b.rng
    w, d, h, th = 1.0, 0.35, 1.8, 0.025
    b.add("shelf_side", box_mesh((th, d, h), (-w / 2 + th / 2, d / 2, h / 2)), wood, T)
    b.add("shelf_side", box_mesh((th, d, h), (w / 2 - th / 2, d / 2, h / 2)), wood, T)
    b.add("shelf_back", box_mesh((w, th, h), (0, th / 2, h / 2)), wood, T)
    levels = np.linspace(0.05, h - th / 2, 5)
    book_tex = b.texture("speckle", "paper")
    for z in levels:
        b.add("shelf_board", box_mesh((w - 2 * th, d, th), (0, d / 2, z)), wood, T)
    for z0, z1 in zip(levels[:-1], levels[1:]):  # a row of books on each board
        x = -w / 2 + th + rng.uniform(0.0, 0.05)
        while True:
            bw = rng.uniform(0.025, 0.07)
            if x + bw > w / 2 - th - 0.01:
                break
            bh = min(rng.uniform(0.15, 0.3), z1 - z0 - th - 0.02)
            bd = rng.uniform(0.18, d - th - 0.02)
            if rng.random() < 0.85:
                c = (x + bw / 2, th + bd / 2 + rng.uniform(0, 0.03), z0 + th / 2 + bh / 2)
                tint = np.clip(rng.uniform(0.3, 1.6, 3), 0.2, 1.6)
                b.add("book", box_mesh((bw, bd, bh), c), book_tex, T, tint=tint)
            x += bw + rng.uniform(0.0, 0.01)


def _cabinet(b: _Builder, T, wood: int) -> None:
    rng = b.rng
    w, d, h = 0.8, 0.5, 0.9
    b.add("cabinet", box_mesh((w, d, h), (0, d / 2, h / 2)), wood, T)
    door = b.texture(str(rng.choice(["planks", "marble", "tiles"])), "any")
    for sx in (-1, 1):  # two doors standing proud of the front, with a handle each
        b.add("cabinet_door", box_mesh((w / 2 - 0.03, 0.02, h - 0.08), (sx * w / 4, d + 0.01, h / 2)), door, T)
        b.add("cabinet_handle", box_mesh((0.02, 0.03, 0.12), (sx * 0.06, d + 0.035, h * 0.6)), wood, T,
              tint=(0.4, 0.4, 0.4))


_PIECES = {"table": (_table, (1.2, 0.7, 0.74)), "shelves": (_shelves, (1.0, 0.35, 1.8)), "cabinet": (_cabinet, (0.8, 0.55, 0.9))}


def _wall_frame(wall: int, along: float, cfg: SynthConfig, yaw_jitter: float = 0.0) -> np.ndarray:
    """T_world_obj for a piece whose back stands against ``wall`` (0:-x, 1:+x, 2:-y, 3:+y)."""
    X, Y = cfg.room_size[0] / 2, cfg.room_size[1] / 2
    gap = 0.02
    if wall == 0:  # into the room = +x
        return pose_xy_yaw(-X + gap, along, -np.pi / 2 + yaw_jitter)
    if wall == 1:
        return pose_xy_yaw(X - gap, along, np.pi / 2 + yaw_jitter)
    if wall == 2:
        return pose_xy_yaw(along, -Y + gap, 0.0 + yaw_jitter)
    return pose_xy_yaw(along, Y - gap, np.pi + yaw_jitter)


def _footprint(T: np.ndarray, w: float, d: float) -> tuple[np.ndarray, np.ndarray]:
    """World xy bounding box of a piece's footprint [-w/2, w/2] x [0, d] placed at T."""
    corners = np.array([[-w / 2, 0, 0], [w / 2, 0, 0], [w / 2, d, 0], [-w / 2, d, 0]])
    xy = (corners @ T[:3, :3].T + T[:3, 3])[:, :2]
    return xy.min(0), xy.max(0)


def _place(b: _Builder, cfg: SynthConfig, placed: list, name: str, w: float, d: float, h: float, jitter: float = 0.0):
    """Find a spot along a wall where the piece fits inside the band and overlaps nothing placed."""
    rng = b.rng
    X, Y = cfg.room_size[0] / 2, cfg.room_size[1] / 2
    band = cfg.furniture_band
    for _ in range(200):
        wall = int(rng.integers(4))
        half = (Y if wall < 2 else X) - w / 2 - 0.05
        if half <= 0:
            continue
        T = _wall_frame(wall, rng.uniform(-half, half), cfg, rng.uniform(-jitter, jitter))
        lo, hi = _footprint(T, w, d)
        inside_room = np.all(lo >= [-X, -Y]) and np.all(hi <= [X, Y])
        # the footprint must stay in the band along its wall: the free floor stays free
        free_lo, free_hi = np.array([-X + band, -Y + band]), np.array([X - band, Y - band])
        in_free = np.all(hi > free_lo) and np.all(lo < free_hi)
        overlap = any(np.all(hi + 0.05 > plo) and np.all(lo - 0.05 < phi) for _, plo, phi, _ in placed)
        if inside_room and not in_free and not overlap:
            placed.append((name, lo, hi, h))
            return T
    return None  # no room left: the piece is skipped (deterministically)


def build_static_scene(cfg: SynthConfig, rng: np.random.Generator) -> StaticScene:
    """Room (floor, ceiling, 4 walls), furniture along the walls (tables, shelves, cabinets, boxes)
    and posters on the walls."""
    noise = ValueNoise(rng)
    b = _Builder(rng)
    _room(b, cfg)
    placed: list = []
    woods = [b.texture("planks", "wood") for _ in range(2)]
    kinds = list(_PIECES)
    for k in range(cfg.furniture):  # table, shelves, cabinet, then again in a random order
        name = kinds[k] if k < len(kinds) else str(rng.choice(kinds))
        make, (w, d, h) = _PIECES[name]
        T = _place(b, cfg, placed, name, w, d, h)
        if T is not None:
            make(b, T, woods[k % 2])
    for k in range(cfg.random_boxes):
        size = rng.uniform([0.25, 0.25, 0.2], [0.7, min(0.6, cfg.furniture_band - 0.1), 0.8])
        T = _place(b, cfg, placed, "box", size[0], size[1], size[2], jitter=np.deg2rad(12))
        if T is None:
            continue
        tex = b.texture(str(rng.choice(["checks", "stripes", "marble", "speckle", "tiles"])), "any")
        b.add("box", box_mesh(size, (0, size[1] / 2, size[2] / 2)), tex, T)
    X, Y, Z = cfg.room_size[0] / 2, cfg.room_size[1] / 2, cfg.room_size[2]
    for k in range(cfg.posters):  # flat pictures on the walls, above whatever stands below them
        for _ in range(50):
            wall = int(rng.integers(4))
            w, h = rng.uniform(0.4, 1.0), rng.uniform(0.3, 0.7)
            half = (Y if wall < 2 else X) - w / 2 - 0.1
            z = rng.uniform(0.9 + h / 2, Z - h / 2 - 0.15)
            T = _wall_frame(wall, rng.uniform(-half, half), cfg)
            lo, hi = _footprint(T, w, 0.05)
            below = max([ph for _, plo, phi, ph in placed if np.all(hi > plo) and np.all(lo < phi)], default=0.0)
            if z - h / 2 > below + 0.05:
                tex = b.texture(str(rng.choice(["checks", "marble", "stripes", "tiles"])), "any")
                b.add("poster", box_mesh((w, 0.01, h), (0, -0.015, z)), tex, T)  # back on the wall, front 1 cm proud
                break
    band = cfg.furniture_band
    return StaticScene(
        b.surfaces,
        b.textures,
        tuple(cfg.room_size),
        np.array([-X + band, -Y + band]),
        np.array([X - band, Y - band]),
        placed,
        noise,
    )


def build_mover(cfg: SynthConfig, rng: np.random.Generator) -> MoverModel:
    """A person as boxes: legs, torso, neck and head, each with its own clothing/skin texture."""
    b = _Builder(rng)
    w, d, h = cfg.mover_size
    trousers = b.texture(str(rng.choice(["checks", "stripes", "speckle"])), "fabric")
    shirt = b.texture(str(rng.choice(["checks", "stripes", "marble", "tiles"])), "fabric")
    skin = b.texture("speckle", "skin")
    b.add("legs", box_mesh((0.75 * d, 0.8 * w, 0.48 * h), (0, 0, 0.24 * h)), trousers)
    b.add("torso", box_mesh((d, w, 0.34 * h), (0, 0, 0.65 * h)), shirt)
    b.add("neck", box_mesh((0.3 * d, 0.22 * w, 0.04 * h), (0, 0, 0.84 * h)), skin)
    b.add("head", box_mesh((0.62 * d, 0.4 * w, 0.14 * h), (0.02 * d, 0, 0.93 * h)), skin)
    return MoverModel(b.surfaces, b.textures, tuple(cfg.mover_size))
