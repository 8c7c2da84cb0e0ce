"""Headless pictures of a run's TSDF map: Open3D's CPU ray casting (``RaycastingScene``), no GUI,
no EGL, so it works on any machine the VO runs on.

- ``render_mesh(mesh, K, T_world_cam, width, height)``: one view, (H, W, 3) uint8 RGB: the hit
  triangle's vertex colours (barycentric, from the ray caster's ``primitive_uvs``) times a
  Lambert term of the triangle normal against the view ray (a headlight, so shape shows on
  flat-coloured surfaces); rays that hit nothing are ``RenderConfig.background``.
- ``render_views(mesh, T_world_cam, K, size)``: two panels side by side, each ``size`` (W, H):
  (a) the scene as the video showed it: the middle camera's view, pulled back along its optical
  axis so more of the map is in front; (b) an oblique view from above that frames the whole
  map, the camera path drawn on it (green start, red end).
- ``write_mesh_png(out_dir)``: DIR/mesh.png from DIR/mesh.ply and DIR/keyframes.txt (atomic).

Poses are ``T_world_cam`` in the OpenCV camera frame (x right, y down, z forward); pixel
``(u, v)`` integer coordinates are pixel centres, as everywhere in scvo.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vo import outputs

MESH_PNG = outputs.MESH_PNG
DEFAULT_HFOV_DEG = 60.0  # the intrinsics guess of sequences.intrinsics when a run states none


@dataclass(frozen=True)
class RenderConfig:
    """How the map pictures look."""

    background: tuple[int, int, int] = (118, 118, 118)  # neutral grey, RGB
    ambient: float = 0.3  # shade of a surface seen edge-on; 1.0 = no shading at all
    plain_colour: tuple[float, float, float] = (0.8, 0.8, 0.8)  # meshes without vertex colours
    view_at: float = 0.5  # panel (a): the camera this far along the trajectory (0 first, 1 last)
    pull_back: float = 0.5  # panel (a): camera moved back by this fraction of its median scene depth
    oblique_elevation_deg: float = 40.0  # panel (b): angle of the view above the mean horizontal
    oblique_hfov_deg: float = 50.0
    fit_margin: float = 1.1  # panel (b): the map's extent times this fills the view
    path_colour: tuple[int, int, int] = (255, 140, 0)  # RGB


@dataclass
class _MeshArrays:
    vertices: np.ndarray  # (V, 3) float32
    triangles: np.ndarray  # (T, 3) int32
    colours: np.ndarray  # (V, 3) float32 in [0, 1]


def load_mesh(mesh_or_path, cfg: RenderConfig = RenderConfig()) -> _MeshArrays:
    """A legacy or tensor Open3D TriangleMesh, or a path to one (PLY/OBJ/...), as arrays; a
    ValueError naming the file when it has no triangles."""
    name = "the mesh"
    if isinstance(mesh_or_path, (str, os.PathLike)):
        import open3d as o3d

        path = Path(mesh_or_path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such mesh file" if not path.exists() else f"{path}: not a file")
        name = str(path)
        mesh_or_path = o3d.io.read_triangle_mesh(str(path))
    if hasattr(mesh_or_path, "to_legacy"):  # open3d.t.geometry.TriangleMesh
        mesh_or_path = mesh_or_path.to_legacy()
    vertices = np.asarray(mesh_or_path.vertices, dtype=np.float32).reshape(-1, 3)
    triangles = np.asarray(mesh_or_path.triangles, dtype=np.int32).reshape(-1, 3)
    if len(triangles) == 0 or len(vertices) == 0:
        raise ValueError(f"{name}: the mesh has no triangles (an empty map, or not a readable mesh file)")
    if mesh_or_path.has_vertex_colors():
        colours = np.clip(np.asarray(mesh_or_path.vertex_colors, dtype=np.float32), 0.0, 1.0)
    else:
        colours = np.broadcast_to(np.asarray(cfg.plain_colour, np.float32), vertices.shape)
    return _MeshArrays(vertices, triangles, colours)


class MeshRenderer:
    """One ray-casting scene (its BVH built once) rendered from any number of cameras."""

    def __init__(self, mesh_or_path, cfg: RenderConfig = RenderConfig()):
        import open3d as o3d

        self.cfg = cfg
        self.mesh = load_mesh(mesh_or_path, cfg)
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor(self.mesh.vertices),
                                  o3d.core.Tensor(self.mesh.triangles.astype(np.uint32)))

    def cast(self, K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int) -> dict[str, np.ndarray]:
        """Open3D's ray-cast answer (t_hit, primitive_ids, primitive_uvs, primitive_normals) and the
        rays, each (H, W, ...)."""
        import open3d as o3d

        K = np.asarray(K, dtype=np.float64).copy()
        # create_rays_pinhole puts pixel (u, v)'s ray through (u + 0.5, v + 0.5); scvo's pixel
        # centres are the integer coordinates, so shift the principal point by half a pixel
        K[0, 2] += 0.5
        K[1, 2] += 0.5
        extrinsic = np.linalg.inv(np.asarray(T_world_cam, dtype=np.float64))
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
            o3d.core.Tensor(K), o3d.core.Tensor(extrinsic), int(width), int(height)
        )
        hits = {k: v.numpy() for k, v in self._scene.cast_rays(rays).items()}
        hits["rays"] = rays.numpy()
        return hits

    def render(self, K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB of the mesh seen by a pinhole camera ``K`` at ``T_world_cam``."""
        hits = self.cast(K, T_world_cam, width, height)
        image = np.empty((height, width, 3), np.uint8)
        image[:] = np.asarray(self.cfg.background, np.uint8)
        hit = np.isfinite(hits["t_hit"])
        if not hit.any():
            return image
        tri = self.mesh.triangles[hits["primitive_ids"][hit].astype(np.int64)]  # (n, 3)
        uv = hits["primitive_uvs"][hit]
        # Open3D's barycentrics: point = (1 - u - v) p0 + u p1 + v p2
        w = np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)[:, :, None]
        colour = (self.mesh.colours[tri] * w).sum(axis=1)
        view = hits["rays"][hit][:, 3:]
        view /= np.linalg.norm(view, axis=1, keepdims=True)
        lambert = np.abs((hits["primitive_normals"][hit] * view).sum(axis=1))  # either face of the surface
        shade = self.cfg.ambient + (1.0 - self.cfg.ambient) * lambert
        image[hit] = np.clip(colour * shade[:, None] * 255.0 + 0.5, 0, 255).astype(np.uint8)
        return image


def render_mesh(mesh, K: np.ndarray, T_world_cam: np.ndarray, width: int, height: int,
                cfg: RenderConfig = RenderConfig()) -> np.ndarray:
    """(H, W, 3) uint8 RGB of ``mesh`` (an Open3D TriangleMesh or a path) seen by a pinhole camera
    ``K`` placed at ``T_world_cam`` (OpenCV frame); background ``cfg.background``."""
    return MeshRenderer(mesh, cfg).render(K, T_world_cam, width, height)


def pinhole_K(width: int, height: int, hfov_deg: float = DEFAULT_HFOV_DEG) -> np.ndarray:
    """Square pixels, principal point at the image centre, horizontal field of view ``hfov_deg``."""
    f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def fit_K(K: np.ndarray, image_size: tuple[int, int], size: tuple[int, int]) -> np.ndarray:
    """``K`` of a ``image_size`` (W, H) image scaled so that image fits a ``size`` panel, centred
    (the panel shows at least the camera's field of view, more along the longer side)."""
    (w0, h0), (w, h) = image_size, size
    s = min(w / w0, h / h0)
    K = np.asarray(K, dtype=np.float64)
    out = K.copy()
    out[0, 0], out[1, 1] = K[0, 0] * s, K[1, 1] * s
    out[0, 2] = (K[0, 2] + 0.5) * s - 0.5 + (w - w0 * s) / 2.0
    out[1, 2] = (K[1, 2] + 0.5) * s - 0.5 + (h - h0 * s) / 2.0
    return out


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """``T_world_cam`` of an OpenCV camera at ``eye`` looking at ``target``, image up along ``up``."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking along up: any sideways axis will do
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, eye
    return T


def project(K: np.ndarray, T_world_cam: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) of world points and whether each is in front of the camera."""
    T_cam_world = np.linalg.inv(T_world_cam)
    p = np.asarray(points, float) @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    front = p[:, 2] > 1e-9
    z = np.where(front, p[:, 2], 1.0)
    uv = np.stack([K[0, 0] * p[:, 0] / z + K[0, 2], K[1, 1] * p[:, 1] / z + K[1, 2]], axis=1)
    return uv, front


def _label(image: np.ndarray, text: str) -> None:
    import cv2

    scale = max(image.shape[0] / 900.0, 0.35)
    thick = max(int(round(scale * 2)), 1)
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    pad = max(int(6 * scale), 3)
    cv2.rectangle(image, (0, 0), (tw + 2 * pad, th + base + 2 * pad), (30, 30, 30), thickness=-1)
    cv2.putText(image, text, (pad, pad + th), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), thick, cv2.LINE_AA)


def _draw_path(image: np.ndarray, K: np.ndarray, T_world_view: np.ndarray, positions: np.ndarray,
               colour: tuple[int, int, int]) -> None:
    import cv2

    uv, front = project(K, T_world_view, positions)
    uv = uv[front]
    if len(uv) == 0:
        return
    thick = max(image.shape[0] // 240, 1)
    pts = np.round(uv * 16).astype(np.int32).reshape(-1, 1, 2)  # 4 fractional bits (shift=4)
    if len(pts) > 1:
        cv2.polylines(image, [pts], False, colour, thick, cv2.LINE_AA, shift=4)
    r = 16 * (thick + 2)
    cv2.circle(image, tuple(int(c) for c in pts[0, 0]), r, (0, 200, 0), -1, cv2.LINE_AA, shift=4)
    cv2.circle(image, tuple(int(c) for c in pts[-1, 0]), r, (220, 0, 0), -1, cv2.LINE_AA, shift=4)


def _framing_K(T_world_cam: np.ndarray, points: np.ndarray, width: int, height: int, margin: float) -> np.ndarray:
    """The pinhole K (square pixels, principal point moved) whose image the points just fill, with
    ``margin`` around them: the tightest framing from a given camera pose."""
    T_cam_world = np.linalg.inv(T_world_cam)
    p = points @ T_cam_world[:3, :3].T + T_cam_world[:3, 3]
    p = p[p[:, 2] > 1e-9]
    if len(p) == 0:
        return pinhole_K(width, height)
    x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    f = min(width / (margin * max(np.ptp(x), 1e-9)), height / (margin * max(np.ptp(y), 1e-9)))
    cx = (width - 1) / 2.0 - f * (x.min() + x.max()) / 2.0
    cy = (height - 1) / 2.0 - f * (y.min() + y.max()) / 2.0
    return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


def _mean_axes(T_world_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The trajectory's mean up (camera -y) and forward (camera z, made orthogonal to up)."""
    R = T_world_cam[:, :3, :3]
    up = -R[:, :, 1].mean(axis=0)
    up /= np.linalg.norm(up)
    forward = R[:, :, 2].mean(axis=0)
    forward -= up * (forward @ up)
    n = np.linalg.norm(forward)
    forward = forward / n if n > 1e-9 else np.cross(up, [1.0, 0.0, 0.0])
    return up, forward / np.linalg.norm(forward)


def render_views(mesh_or_path, T_world_cam: np.ndarray, K: np.ndarray | None = None,
                 size: tuple[int, int] = (640, 480), image_size: tuple[int, int] | None = None,
                 cfg: RenderConfig = RenderConfig()) -> np.ndarray:
    """Two panels of ``size`` (W, H) each, side by side (H, 2W, 3) uint8 RGB: (a) the view of the
    camera ``cfg.view_at`` along the trajectory, pulled back ``cfg.pull_back`` of its median scene
    depth, (b) an oblique view from above fitting the whole map, the camera path on it. ``K``: the
    run's intrinsics for images of ``image_size`` (W, H; default from the principal point); None: a
    60 deg horizontal field of view."""
    width, height = int(size[0]), int(size[1])
    renderer = MeshRenderer(mesh_or_path, cfg)
    T_world_cam = np.asarray(T_world_cam, dtype=np.float64).reshape(-1, 4, 4)
    if len(T_world_cam) == 0:
        raise ValueError("render_views: the trajectory has no poses")
    positions = T_world_cam[:, :3, 3]
    vertices = renderer.mesh.vertices.astype(np.float64)

    # (a) the middle camera (``view_at``), pulled back: a panning video's map spreads to both sides of it
    if K is None:
        K_a = pinhole_K(width, height)
    else:
        K = np.asarray(K, dtype=np.float64)
        if image_size is None:
            image_size = (int(round(2 * K[0, 2] + 1)), int(round(2 * K[1, 2] + 1)))
        K_a = fit_K(K, image_size, (width, height))
    i_view = int(round(min(max(cfg.view_at, 0.0), 1.0) * (len(T_world_cam) - 1)))
    T_view = T_world_cam[i_view]
    z = (vertices - T_view[:3, 3]) @ T_view[:3, 2]
    ahead = z[z > 0]
    depth = float(np.median(ahead)) if len(ahead) else float(np.linalg.norm(np.ptp(vertices, axis=0)))
    T_a = T_view.copy()
    T_a[:3, 3] -= T_view[:3, 2] * cfg.pull_back * depth
    panel_a = renderer.render(K_a, T_a, width, height)
    _label(panel_a, f"(a) view of camera {i_view + 1}/{len(T_world_cam)}, pulled back")

    # (b) oblique from above, fitting the map's robust extent (stray TSDF blobs left out) and the path
    up, forward = _mean_axes(T_world_cam)
    lo, hi = np.percentile(vertices, 1, axis=0), np.percentile(vertices, 99, axis=0)
    kept = vertices[np.all((vertices >= lo) & (vertices <= hi), axis=1)]
    fit = np.concatenate([kept[:: max(len(kept) // 20000, 1)], positions])
    lo, hi = fit.min(axis=0), fit.max(axis=0)
    centre = (lo + hi) / 2.0
    radius = max(float(np.linalg.norm(hi - lo)) / 2.0, 1e-6)
    dist = radius / math.sin(math.radians(cfg.oblique_hfov_deg) / 2.0)
    el = math.radians(cfg.oblique_elevation_deg)
    eye = centre - forward * math.cos(el) * dist + up * math.sin(el) * dist
    T_b = look_at(eye, centre, up)
    K_b = _framing_K(T_b, fit, width, height, cfg.fit_margin)
    panel_b = renderer.render(K_b, T_b, width, height)
    _draw_path(panel_b, K_b, T_b, positions, cfg.path_colour)
    _label(panel_b, f"(b) from above, {cfg.oblique_elevation_deg:.0f} deg; keyframe path green->red")

    panel_b[:, 0] = (30, 30, 30)  # a thin divider
    return np.concatenate([panel_a, panel_b], axis=1)


def run_intrinsics(out_dir: str | os.PathLike) -> tuple[np.ndarray | None, tuple[int, int] | None]:
    """(K, image size (W, H)) of a run folder's images: metrics.json's sequence K when the run has
    finished; else config.yaml's ``size`` with a 60 deg horizontal field of view; else (None, None)."""
    out = Path(out_dir)
    try:
        seq = json.loads((out / outputs.METRICS).read_text()).get("sequence") or {}
        K, wh = seq.get("K"), seq.get("size")
        if K is not None and wh is not None:
            return np.asarray(K, dtype=np.float64).reshape(3, 3), (int(wh[0]), int(wh[1]))
    except (OSError, ValueError, AttributeError, TypeError):
        pass
    import yaml

    try:  # a damaged config only costs the intrinsics
        wh = (yaml.safe_load((out / outputs.CONFIG).read_text()) or {}).get("size")
        if wh is not None:
            w, h = int(wh[0]), int(wh[1])
            return pinhole_K(w, h), (w, h)
    except (OSError, yaml.YAMLError, ValueError, AttributeError, TypeError, IndexError, KeyError):
        pass
    return None, None


def write_mesh_png(out_dir: str | os.PathLike, K: np.ndarray | None = None,
                   image_size: tuple[int, int] | None = None, size: tuple[int, int] = (640, 480),
                   out: str | os.PathLike | None = None, cfg: RenderConfig = RenderConfig()) -> Path:
    """DIR/mesh.png (or ``out``) from DIR/mesh.ply and DIR/keyframes.txt (trajectory.txt when there
    are no keyframes), written atomically; returns its path. ``K``/``image_size``: the run's
    intrinsics (the run loop knows them); without them ``run_intrinsics(DIR)``. ``size``: one panel."""
    from sequences.trajectory import read_trajectory

    run = Path(out_dir)
    if not run.is_dir():
        raise FileNotFoundError(f"{run}: no such run folder" if not run.exists() else f"{run}: not a folder")
    mesh_path = run / outputs.MESH
    if not mesh_path.is_file():
        raise FileNotFoundError(f"{mesh_path}: not found (the run wrote no map: fusion off, or not finished)")
    traj_path = next((run / n for n in (outputs.KEYFRAMES, outputs.TRAJECTORY) if (run / n).is_file()), None)
    if traj_path is None:
        raise FileNotFoundError(f"{run / outputs.KEYFRAMES}: not found (nor {outputs.TRAJECTORY})")
    import cv2  # after the checks: a missing file answers without loading OpenCV

    poses = read_trajectory(traj_path).T_world_cam
    if K is None:
        K, image_size = run_intrinsics(run)
    image = render_views(mesh_path, poses, K, size, image_size, cfg)
    target = Path(out) if out is not None else run / MESH_PNG
    target.parent.mkdir(parents=True, exist_ok=True)
    with outputs.atomic_output(target) as tmp:
        if not cv2.imwrite(str(tmp), cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 6]):
            raise outputs.OutputWriteError(f"{target}: could not be written")
    return target
