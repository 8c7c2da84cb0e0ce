"""Ray-cast RGB, metric z-depth and the moving-object mask with Open3D's ``RaycastingScene``.

The static scene is one ``RaycastingScene`` built once. Each mover has its own scene, built once in
its body frame; per frame the camera rays are moved into the mover's frame instead of moving the
mover (a rigid motion keeps ray parameters, so ``t_hit`` is the same), and only the rays inside the
projection of the mover's bounding box are cast. The nearest hit wins.

Ray directions are K^-1 [u, v, 1] (z = 1 in the camera frame), so ``t_hit`` is the z-depth that
``depth.geometry.backproject`` expects, with pixel centres at integer (u, v).

Shading is Lambertian with two fixed world-frame directional lights plus ambient: view-independent,
so a static surface point has the same brightness in every frame (brightness constancy), up to the
sensor noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sequences.synth.config import SynthConfig
from sequences.synth.scene import MoverModel, StaticScene, Surface
from sequences.synth.textures import evaluate_texture


def intrinsics(cfg: SynthConfig) -> np.ndarray:
    """3x3 K for the configured size and horizontal field of view (square pixels, pixel centres at
    integer coordinates, principal point offset by ``principal_offset`` of the size)."""
    fx = (cfg.width / 2) / np.tan(np.deg2rad(cfg.fov_deg) / 2)
    cx = (cfg.width - 1) / 2 + cfg.principal_offset[0] * cfg.width
    cy = (cfg.height - 1) / 2 + cfg.principal_offset[1] * cfg.height
    return np.array([[fx, 0.0, cx], [0.0, fx, cy], [0.0, 0.0, 1.0]])


@dataclass
class RenderedFrame:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 z-depth in metres, 0 where no surface was hit
    mask: np.ndarray  # (H, W) bool, True where a mover is the nearest surface
    surface: np.ndarray  # (H, W) int32 index into Renderer.surfaces, -1 where nothing was hit
    mover: np.ndarray  # (H, W) int16 index of the mover seen, -1 elsewhere
    cos_incidence: np.ndarray  # (H, W) float32 |cos| of the angle between ray and surface normal, 0 on a miss


# the 12 edges of a box whose corner i has coordinates given by the bits of i
_BOX_EDGES = np.array([(i, i | (1 << k)) for i in range(8) for k in range(3) if not i & (1 << k)])


def _rotate(p: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Rows of p (N, 3) rotated by R (3, 3). einsum, not ``p @ R.T``: a BLAS call on such thin
    matrices starts a thread pool that fights Open3D's threads for the cores (measured: up to 50x
    slower on 2 busy cores)."""
    return np.einsum("ij,nj->ni", R.astype(p.dtype), p)


def _unit(v) -> np.ndarray:
    v = np.asarray(v, np.float64)
    return (v / np.linalg.norm(v)).astype(np.float32)


def _face_tables(vertices: np.ndarray, triangles: np.ndarray, R_obj_frame: np.ndarray, t_obj_frame: np.ndarray):
    """Per triangle: the affine map (2, 3), (2,) from a point in the frame the triangle is cast in to
    the in-plane texture coordinates (u, v) of its face, and its unit normal in that frame.

    Faces are axis-aligned in their object's frame: (u, v) are the two object coordinates across
    the face's normal axis, and each of a box's six faces gets its own offset into the noise lattice.
    """
    v = vertices[triangles].astype(np.float64)  # (T, 3, 3)
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n_obj = n @ R_obj_frame.T
    axis = np.argmax(np.abs(n_obj), axis=1)
    sign = n_obj[np.arange(len(n)), axis] > 0
    ua = np.where(axis == 0, 1, 0)
    va = np.where(axis == 2, 1, 2)
    A = np.stack([R_obj_frame[ua], R_obj_frame[va]], 1)  # (T, 2, 3)
    b = np.stack([t_obj_frame[ua] + (axis * 2 + sign) * 53.71, t_obj_frame[va]], 1)
    return A.astype(np.float32), b.astype(np.float32), n.astype(np.float32)


class Renderer:
    """Renders frames of one scene and its movers at a fixed camera K and size.

    Everything a pixel needs besides its hit point (texture, tint, face plane, normal) is looked up
    per triangle from tables built once, so a frame is a few casts and vectorised gathers.
    """

    def __init__(self, scene: StaticScene, movers: list[MoverModel], K: np.ndarray, cfg: SynthConfig):
        import open3d as o3d

        self._o3d = o3d
        self.K = np.asarray(K, np.float64)
        self.width, self.height = cfg.width, cfg.height
        self.cfg = cfg
        self.noise = scene.noise
        u, v = np.meshgrid(np.arange(cfg.width, dtype=np.float64), np.arange(cfg.height, dtype=np.float64))
        pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1)
        self.rays_cam = (pix @ np.linalg.inv(self.K).T).astype(np.float32)  # z = 1: t_hit is depth

        # flat tables over all surfaces and triangles: static first, then each mover's parts
        self.surfaces: list[Surface] = []
        self.textures = list(scene.textures)
        tables: list[tuple] = []  # (A, b, normal, surface index) per surface
        n_tri = 0

        def add(rs, surface, verts_in_frame, R_obj_frame, t_obj_frame):
            nonlocal n_tri
            gid = rs.add_triangles(o3d.core.Tensor(verts_in_frame), o3d.core.Tensor(surface.triangles.astype(np.uint32)))
            A, b, nrm = _face_tables(verts_in_frame, surface.triangles, R_obj_frame, t_obj_frame)
            tables.append((A, b, nrm, np.full(len(A), len(self.surfaces), np.int32)))
            self.surfaces.append(surface)
            base = n_tri
            n_tri += len(A)
            return gid, base

        self.static = o3d.t.geometry.RaycastingScene()
        bases = []
        for s in scene.surfaces:
            T_obj_world = np.linalg.inv(s.T_world_obj)
            bases.append(add(self.static, s, s.world_vertices(), T_obj_world[:3, :3], T_obj_world[:3, 3]))
        self._static_base = self._lookup(bases)
        self.n_static = len(scene.surfaces)

        self.movers = movers
        self._mover_scenes, self._mover_base, self._mover_corners = [], [], []
        for model in movers:
            rs = o3d.t.geometry.RaycastingScene()
            tex_offset = len(self.textures)
            self.textures.extend(model.textures)
            bases = []
            for s in model.surfaces:  # cast in the body frame, which is also the parts' object frame
                part = Surface(s.name, s.vertices, s.triangles, s.texture + tex_offset, s.tint)
                bases.append(add(rs, part, s.vertices, np.eye(3), np.zeros(3)))
            self._mover_scenes.append(rs)
            self._mover_base.append(self._lookup(bases))
            v = model.body_vertices()
            lo, hi = v.min(0), v.max(0)
            self._mover_corners.append(np.array([[(lo, hi)[(i >> k) & 1][k] for k in range(3)] for i in range(8)]))

        self._tri_A = np.concatenate([t[0] for t in tables])
        self._tri_b = np.concatenate([t[1] for t in tables])
        self._tri_normal = np.concatenate([t[2] for t in tables])
        self._tri_surface = np.concatenate([t[3] for t in tables])
        tex_of_surface = np.array([s.texture for s in self.surfaces], np.int32)
        tint = np.stack([s.tint for s in self.surfaces]).astype(np.float32)
        if len(self.textures) >= 2**15:
            raise ValueError(f"synth: {len(self.textures)} textures is too many (at most 32767)")
        self._tri_texture = tex_of_surface[self._tri_surface].astype(np.int16)
        self._tri_tint = tint[self._tri_surface]
        self._lights = [
            (_unit(cfg.light_dir), np.float32(cfg.light_strength)),
            (_unit(cfg.fill_dir), np.float32(cfg.fill_strength)),
        ]

    @staticmethod
    def _lookup(pairs: list[tuple[int, int]]) -> np.ndarray:
        """geometry id -> first global triangle index of that geometry."""
        table = np.zeros(max(g for g, _ in pairs) + 1, np.int64)
        for g, base in pairs:
            table[g] = base
        return table

    def _cast(self, scene, origin: np.ndarray, dirs: np.ndarray, base: np.ndarray):
        """Cast rays; returns t_hit (inf on a miss), hit mask, global triangle index (-1 on a miss)."""
        rays = np.empty((len(dirs), 6), np.float32)
        rays[:, :3] = origin
        rays[:, 3:] = dirs
        ans = scene.cast_rays(self._o3d.core.Tensor(rays))
        t_hit = ans["t_hit"].numpy()
        hit = np.isfinite(t_hit)
        gid = np.where(hit, ans["geometry_ids"].numpy(), 0)
        tri = np.where(hit, base[gid] + ans["primitive_ids"].numpy(), -1)
        return t_hit, hit, tri

    def _mover_pixels(self, m: int, T_cam_mover: np.ndarray) -> np.ndarray:
        """Flat indices of the pixels inside the projection of mover m's bounding box, clipped at a
        near plane (the box may straddle the camera's plane when it is beside the camera)."""
        near = 0.01
        c = self._mover_corners[m] @ T_cam_mover[:3, :3].T + T_cam_mover[:3, 3]  # (8, 3), tiny
        a, b = c[_BOX_EDGES[:, 0]], c[_BOX_EDGES[:, 1]]
        cross = (a[:, 2] - near) * (b[:, 2] - near) < 0
        w = (near - a[cross, 2]) / (b[cross, 2] - a[cross, 2])
        pts = np.concatenate([c[c[:, 2] >= near], a[cross] + w[:, None] * (b[cross] - a[cross])])
        if len(pts) == 0:
            return np.zeros(0, np.int64)  # wholly behind the camera
        uv = (pts @ self.K.T)[:, :2] / pts[:, 2:3]
        u0 = max(int(np.floor(uv[:, 0].min())) - 1, 0)
        v0 = max(int(np.floor(uv[:, 1].min())) - 1, 0)
        u1 = min(int(np.ceil(uv[:, 0].max())) + 1, self.width - 1)
        v1 = min(int(np.ceil(uv[:, 1].max())) + 1, self.height - 1)
        if u0 > u1 or v0 > v1:
            return np.zeros(0, np.int64)
        vv, uu = np.mgrid[v0 : v1 + 1, u0 : u1 + 1]
        return (vv * self.width + uu).ravel()

    def render_frame(
        self, T_world_cam: np.ndarray, T_world_movers: list[np.ndarray], rng: np.random.Generator | None = None
    ) -> RenderedFrame:
        """Render one view. ``rng`` draws the sensor noise (none without it)."""
        R_wc = T_world_cam[:3, :3].astype(np.float32)
        t_wc = T_world_cam[:3, 3].astype(np.float32)
        dirs = _rotate(self.rays_cam, R_wc)  # world-frame directions, still z = 1 in the camera frame
        depth, hit, tri = self._cast(self.static, t_wc, dirs, self._static_base)
        # the hit point in the frame its triangle's tables use: world (static), body (movers)
        point = t_wc + np.where(hit, depth, 0)[:, None] * dirs
        mover = np.full(len(dirs), -1, np.int16)
        T_cam_world = np.linalg.inv(T_world_cam)
        for m, T_wm in enumerate(T_world_movers):
            sel = self._mover_pixels(m, T_cam_world @ T_wm)
            if len(sel) == 0:
                continue
            R_mw = T_wm[:3, :3].T.astype(np.float32)
            o_m = (R_mw @ (t_wc - T_wm[:3, 3].astype(np.float32))).astype(np.float32)
            d_m = _rotate(dirs[sel], R_mw)
            th, h, tr = self._cast(self._mover_scenes[m], o_m, d_m, self._mover_base[m])
            closer = h & (th < depth[sel])
            idx = sel[closer]
            depth[idx] = th[closer]
            tri[idx] = tr[closer]
            mover[idx] = m
            point[idx] = o_m + th[closer, None] * d_m[closer]

        hit = tri >= 0
        rgb = np.zeros((len(dirs), 3), np.float32)
        cos = np.zeros(len(dirs), np.float32)
        idx = np.flatnonzero(hit)
        if len(idx):
            rgb[idx], cos[idx] = self._shade(idx, depth[idx], dirs[idx], point[idx], tri[idx], mover[idx], T_world_movers)
        if rng is not None and self.cfg.rgb_noise_std > 0:
            rgb += rng.standard_normal(rgb.shape, dtype=np.float32) * np.float32(self.cfg.rgb_noise_std)
        h, w = self.height, self.width
        return RenderedFrame(
            rgb=np.clip(np.rint(rgb), 0, 255).astype(np.uint8).reshape(h, w, 3),
            depth=np.where(hit, depth, 0).astype(np.float32).reshape(h, w),
            mask=(mover >= 0).reshape(h, w),
            surface=np.where(hit, self._tri_surface[np.maximum(tri, 0)], -1).astype(np.int32).reshape(h, w),
            mover=mover.reshape(h, w),
            cos_incidence=cos.reshape(h, w),
        )

    def _shade(self, idx, depth, d, point, tri, mover, T_world_movers) -> tuple[np.ndarray, np.ndarray]:
        """Texture albedo x Lambertian shading, 0..255, and |cos| of the incidence angle, for the hit
        pixels ``idx`` (arrays given for those pixels only)."""
        n = self._tri_normal[tri]
        for m, T_wm in enumerate(T_world_movers):  # movers' normals: body frame -> world
            on_m = np.flatnonzero(mover == m)
            if len(on_m):
                n[on_m] = _rotate(n[on_m], T_wm[:3, :3])
        dn = np.einsum("ij,ij->i", n, d)
        n *= np.where(dn > 0, np.float32(-1), np.float32(1))[:, None]  # the visible side faces the camera
        cos = np.abs(dn) / np.sqrt(np.einsum("ij,ij->i", d, d))
        footprint = depth / np.float32(self.K[0, 0]) / np.maximum(cos, np.float32(0.2))
        uv = np.einsum("nij,nj->ni", self._tri_A[tri], point) + self._tri_b[tri]
        u, v = np.ascontiguousarray(uv[:, 0]), np.ascontiguousarray(uv[:, 1])

        tex = self._tri_texture[tri]
        order = np.argsort(tex, kind="stable")  # int16 ids: numpy's stable sort is a radix sort
        bounds = np.flatnonzero(np.diff(tex[order])) + 1
        albedo = np.empty((len(idx), 3), np.float32)
        for group in np.split(order, bounds):  # one vectorised call per texture, not per pixel
            k = int(tex[group[0]])
            albedo[group] = evaluate_texture(self.textures[k], self.noise, u[group], v[group], footprint[group])
        albedo *= self._tri_tint[tri]
        shade = np.full(len(idx), self.cfg.ambient, np.float32)
        for l_dir, strength in self._lights:
            shade += strength * np.maximum(np.einsum("nj,j->n", n, l_dir), np.float32(0))
        return albedo * (shade * np.float32(255.0))[:, None], cos
