"""rerun logging for the VO loop: frames, depth, masks, the camera, trajectories, the pose graph,
the map and per-stage timings, on the ``frame`` (sequence) and ``time`` (duration) timelines.

Modes (``--rerun save FILE | spawn | serve | off``): ``save`` writes an .rrd (no viewer, nothing
leaves the machine), ``spawn`` starts a local viewer, ``serve`` serves gRPC for a viewer to
connect to, ``off`` does nothing: every method returns at once and rerun is not even imported.

The SDK batches and sends on its own thread, so logging does not block the loop; what costs time
here is preparing data, so images are downscaled and JPEG-compressed and depth/masks are logged
every N frames (``RerunLogConfig``). Each logger owns its own ``RecordingStream`` (no global state).

Entity layout (world = the trajectory's world frame):
  world/camera                 Transform3D T_world_cam (camera-to-world = rerun's parent-from-child)
  world/camera/image           Pinhole (RDF: OpenCV axes) + RGB image
  world/camera/image/depth     DepthImage (metres)      world/camera/image/mask  SegmentationImage
  world/trajectory/<name>      LineStrips3D (estimated, ground_truth, ...)
  world/graph/keyframes        Points3D      world/graph/<kind>  LineStrips3D (odometry, covisibility, loop)
  world/map                    Mesh3D or Points3D          timings/<stage>  Scalars (ms)
  log                          TextLog (events such as accepted loop closures)
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Literal

import numpy as np

Mode = Literal["save", "spawn", "serve", "off"]
MODES = ("save", "spawn", "serve", "off")

# edge kind -> RGB; loop closures stand out
EDGE_COLOURS = {"odometry": (160, 160, 160), "covisibility": (80, 140, 255), "loop": (255, 40, 40)}
TRAJECTORY_COLOURS = {"estimated": (255, 160, 0), "ground_truth": (40, 200, 80)}


@dataclasses.dataclass
class RerunLogConfig:
    image_every: int = 1  # log the RGB image every N frames (0 = never)
    depth_every: int = 5  # log depth and mask every N frames (0 = never)
    image_scale: float = 0.5  # downscale images (and K) by this before logging
    jpeg_quality: int = 80
    trajectory_every: int = 10  # trajectory_due(): re-log full trajectories every N frames
    map_every: int = 20  # map_due(): re-log the map every N keyframes
    grpc_port: int | None = None  # serve / spawn port (None: rerun's default)


def parse_rerun_spec(values: Sequence[str] | str | None) -> tuple[str, str | None]:
    """``--rerun`` values -> (mode, path): ["save", FILE] | ["spawn"] | ["serve"] | ["off"]."""
    if values is None:
        return "off", None
    if isinstance(values, str):
        values = values.split()
    values = list(values)
    if not values or values[0] not in MODES:
        raise ValueError(f"--rerun: expected one of save FILE | spawn | serve | off, got {' '.join(values)!r}")
    mode = values[0]
    if mode == "save":
        if len(values) != 2:
            raise ValueError("--rerun save needs exactly one FILE (e.g. --rerun save run.rrd)")
        return mode, values[1]
    if len(values) != 1:
        raise ValueError(f"--rerun {mode} takes no further argument, got {' '.join(values[1:])!r}")
    return mode, None


class RerunLogger:
    def __init__(
        self,
        mode: Mode = "off",
        path: str | os.PathLike | None = None,
        app_id: str = "scvo",
        cfg: RerunLogConfig | None = None,
    ):
        if mode not in MODES:
            raise ValueError(f"rerun mode must be one of {', '.join(MODES)}, got {mode!r}")
        if mode == "save" and path is None:
            raise ValueError("rerun mode 'save' needs a path for the .rrd file")
        self.mode = mode
        self.cfg = cfg or RerunLogConfig()
        self.path = Path(path) if path is not None else None
        self.url: str | None = None  # serve mode: where a viewer connects
        self._rec = None
        self._frame = 0
        if mode == "off":
            return
        import rerun as rr

        self._rr = rr
        self._rec = rr.RecordingStream(app_id)
        if mode == "save":
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._rec.save(self.path)
        elif mode == "spawn":
            kw = {} if self.cfg.grpc_port is None else {"port": self.cfg.grpc_port}
            self._rec.spawn(**kw)
        else:
            kw = {} if self.cfg.grpc_port is None else {"grpc_port": self.cfg.grpc_port}
            self.url = self._rec.serve_grpc(**kw)
        self._rec.log(
            "world/camera/image/mask",
            rr.AnnotationContext([(0, "background", (0, 0, 0, 0)), (1, "moving", (255, 0, 255, 160))]),
            static=True,
        )

    @property
    def enabled(self) -> bool:
        return self._rec is not None

    # --- time -----------------------------------------------------------------------------------

    def set_frame(self, frame_index: int, timestamp: float) -> None:
        """Set both timelines for what follows: ``frame`` = index, ``time`` = seconds."""
        self._frame = int(frame_index)
        if self._rec is None:
            return
        self._rec.set_time("frame", sequence=int(frame_index))
        self._rec.set_time("time", duration=float(timestamp))

    def trajectory_due(self) -> bool:
        n = self.cfg.trajectory_every
        return self._rec is not None and n > 0 and self._frame % n == 0

    def map_due(self, n_keyframes: int) -> bool:
        """True when the map should be re-logged (so the caller only extracts a mesh when needed)."""
        n = self.cfg.map_every
        return self._rec is not None and n > 0 and n_keyframes > 0 and n_keyframes % n == 0

    # --- per frame ------------------------------------------------------------------------------

    def log_frame(
        self,
        image: np.ndarray | None,
        K: np.ndarray,
        T_world_cam: np.ndarray | None,
        depth_m: np.ndarray | None = None,
        mask: np.ndarray | None = None,
    ) -> None:
        """The camera (pose + pinhole) every frame; image, depth and mask at their configured rates."""
        if self._rec is None:
            return
        rr, rec, c = self._rr, self._rec, self.cfg
        if T_world_cam is not None:
            T = np.asarray(T_world_cam, dtype=np.float64)
            rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        size = None
        for a in (image, depth_m, mask):
            if a is not None:
                size = np.asarray(a).shape[:2]
                break
        if size is None:
            return
        h, w = size
        s = float(c.image_scale)
        hs, ws = max(1, round(h * s)), max(1, round(w * s))
        sx, sy = ws / w, hs / h
        K = np.asarray(K, dtype=np.float64)
        K_log = K.copy()
        K_log[0, :] *= sx
        K_log[1, :] *= sy
        # pixel centres: (u + 0.5) * s - 0.5 in the project's convention; rerun's image pixels
        # span [i, i + 1], so its principal point is the project's + 0.5
        K_log[0, 2] = (K[0, 2] + 0.5) * sx
        K_log[1, 2] = (K[1, 2] + 0.5) * sy
        rec.log("world/camera/image", rr.Pinhole(image_from_camera=K_log, resolution=[ws, hs], camera_xyz=rr.ViewCoordinates.RDF))
        import cv2

        if image is not None and c.image_every > 0 and self._frame % c.image_every == 0:
            img = np.asarray(image)
            if img.dtype != np.uint8:
                img = (np.clip(img, 0, 1) * 255).astype(np.uint8)
            if (hs, ws) != (h, w):
                img = cv2.resize(img, (ws, hs), interpolation=cv2.INTER_AREA)
            rec.log("world/camera/image", rr.Image(img).compress(jpeg_quality=int(c.jpeg_quality)))
        if c.depth_every > 0 and self._frame % c.depth_every == 0:
            if depth_m is not None:
                d = np.asarray(depth_m, dtype=np.float32)
                if (hs, ws) != (h, w):
                    d = cv2.resize(d, (ws, hs), interpolation=cv2.INTER_NEAREST)  # no mixing with invalid 0
                rec.log("world/camera/image/depth", rr.DepthImage(d, meter=1.0))
            if mask is not None:
                m = np.asarray(mask).astype(np.uint8)
                if (hs, ws) != (h, w):
                    m = cv2.resize(m, (ws, hs), interpolation=cv2.INTER_NEAREST)
                rec.log("world/camera/image/mask", rr.SegmentationImage(m))

    def log_timings(self, timings_ms: Mapping[str, float]) -> None:
        """Per-stage timings in ms, one scalar series per stage under timings/<stage>."""
        if self._rec is None:
            return
        for stage, ms in timings_ms.items():
            self._rec.log(f"timings/{stage}", self._rr.Scalars(float(ms)))

    def log_scalars(self, prefix: str, values: Mapping[str, float | None]) -> None:
        """Scalars under <prefix>/<name> (None values are skipped)."""
        if self._rec is None:
            return
        for name, v in values.items():
            if v is not None:
                self._rec.log(f"{prefix}/{name}", self._rr.Scalars(float(v)))

    def log_event(self, text: str, level: str = "INFO") -> None:
        if self._rec is None:
            return
        self._rec.log("log", self._rr.TextLog(text, level=level))

    # --- trajectories, graph, map ---------------------------------------------------------------

    def log_trajectory(self, name: str, positions: np.ndarray, colour: Iterable[int] | None = None) -> None:
        """A trajectory (N, 3) of camera centres as one line strip under world/trajectory/<name>."""
        if self._rec is None:
            return
        p = np.asarray(positions, dtype=np.float32).reshape(-1, 3)
        rgb = tuple(colour) if colour is not None else TRAJECTORY_COLOURS.get(name, (255, 255, 255))
        self._rec.log(f"world/trajectory/{name}", self._rr.LineStrips3D([p], colors=[rgb], radii=0.004))

    def log_graph(self, T_world_kf: Mapping[int, np.ndarray], edges: Iterable[tuple[int, int, str]]) -> None:
        """Keyframe positions and the pose-graph edges, one entity per edge kind (loops in red)."""
        if self._rec is None:
            return
        rr, rec = self._rr, self._rec
        ids = list(T_world_kf)
        if not ids:
            return
        pos = np.stack([np.asarray(T_world_kf[k], dtype=np.float64)[:3, 3] for k in ids]).astype(np.float32)
        row = {k: r for r, k in enumerate(ids)}
        rec.log("world/graph/keyframes", rr.Points3D(pos, radii=0.01, colors=[(255, 220, 0)]))
        by_kind: dict[str, list[tuple[int, int]]] = {kind: [] for kind in EDGE_COLOURS}
        for i, j, kind in edges:
            if i in row and j in row:
                by_kind.setdefault(kind, []).append((row[i], row[j]))
        for kind, pairs in by_kind.items():
            segs = pos[np.asarray(pairs, dtype=np.int64).reshape(-1, 2)]  # (E, 2, 3)
            rec.log(
                f"world/graph/{kind}",
                rr.LineStrips3D(segs, colors=[EDGE_COLOURS.get(kind, (255, 255, 255))], radii=0.006 if kind == "loop" else 0.002),
            )

    def log_map(self, geometry, final: bool = False) -> None:
        """The fused map: a legacy Open3D TriangleMesh (Mesh3D) or PointCloud / (N, 3) points (Points3D)."""
        if self._rec is None:
            return
        rr, rec = self._rr, self._rec
        path = "world/map"
        if hasattr(geometry, "triangles") and len(geometry.triangles):
            v = np.asarray(geometry.vertices, dtype=np.float32)
            kw = {}
            if geometry.has_vertex_colors():
                kw["vertex_colors"] = (np.asarray(geometry.vertex_colors) * 255).clip(0, 255).astype(np.uint8)
            if geometry.has_vertex_normals():
                kw["vertex_normals"] = np.asarray(geometry.vertex_normals, dtype=np.float32)
            rec.log(path, rr.Mesh3D(vertex_positions=v, triangle_indices=np.asarray(geometry.triangles, dtype=np.uint32), **kw))
            what = f"{len(v)} vertices, {len(geometry.triangles)} triangles"
        else:
            if hasattr(geometry, "points"):
                p = np.asarray(geometry.points, dtype=np.float32)
                colors = (np.asarray(geometry.colors) * 255).clip(0, 255).astype(np.uint8) if geometry.has_colors() else None
            else:
                p, colors = np.asarray(geometry, dtype=np.float32).reshape(-1, 3), None
            rec.log(path, rr.Points3D(p, colors=colors, radii=0.005))
            what = f"{len(p)} points"
        if final:
            self.log_event(f"final map: {what}")

    # --- lifetime -------------------------------------------------------------------------------

    def close(self) -> None:
        """Flush what is queued (the .rrd is complete afterwards) and disconnect."""
        if self._rec is None:
            return
        self._rec.flush()
        self._rec.disconnect()
        self._rec = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
