"""``generate_sequence``: render a whole synthetic sequence and write it in the TUM layout."""

from __future__ import annotations

import os
import shutil
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sequences.synth.config import SynthConfig
from sequences.synth.motion import camera_trajectory, frame_times, mover_trajectories
from sequences.synth.pseudo_depth import simulate_pseudo_depth
from sequences.synth.render import Renderer, intrinsics
from sequences.synth.scene import MoverModel, StaticScene, build_mover, build_static_scene
from sequences.synth.sensor import simulate_sensor_depth

DEPTH_SCALE = 5000.0  # TUM: depth PNG value = metres x 5000
IMAGE_DIRS = ("rgb", "depth", "mask", "pseudo_depth")
LAYOUT_FILES = (
    "rgb.txt", "depth.txt", "mask.txt", "groundtruth.txt", "cam.txt", "sequence.yaml",
    "scene_static.ply", "movers.ply", "movers.txt", "synth_config.yaml",
)  # fmt: skip


def timestamp_name(t: float) -> str:
    return f"{t:.6f}"


def _prepare(out: Path, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise FileExistsError(f"{out}: directory is not empty (pass --overwrite to replace a synthetic sequence)")
        if not (out / "synth_config.yaml").is_file():
            # never delete someone's real sequence: only a previous `scvo synth` output is replaced
            raise FileExistsError(
                f"{out}: not empty and not a synthetic sequence (no synth_config.yaml); refusing to overwrite it"
            )
        for name in IMAGE_DIRS:
            if (out / name).is_dir():
                shutil.rmtree(out / name)
        for name in LAYOUT_FILES:
            (out / name).unlink(missing_ok=True)
    for name in IMAGE_DIRS:
        (out / name).mkdir(parents=True, exist_ok=True)


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _file_list(header: str, names: list[str], folder: str, ext: str) -> str:
    lines = [f"# {header}", "# timestamp filename"]
    lines += [f"{n} {folder}/{n}{ext}" for n in names]
    return "\n".join(lines) + "\n"


def sample_mover_surfaces(model: MoverModel, T_world_mover: np.ndarray, per_frame: int, rng) -> np.ndarray:
    """Points (N * per_frame, 3) drawn uniformly over the mover's surface at each of its N poses."""
    v = np.concatenate([s.vertices[s.triangles] for s in model.surfaces]).astype(np.float64)  # (T, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
    n = len(T_world_mover)
    tri = rng.choice(len(v), size=(n, per_frame), p=area / area.sum())
    a, b = rng.random((2, n, per_frame, 1))
    flip = (a + b) > 1  # fold the unit square onto the triangle: uniform barycentric samples
    a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
    t = v[tri]
    body = t[..., 0, :] + a * (t[..., 1, :] - t[..., 0, :]) + b * (t[..., 2, :] - t[..., 0, :])
    world = np.einsum("nij,npj->npi", T_world_mover[:, :3, :3], body) + T_world_mover[:, None, :3, 3]
    return world.reshape(-1, 3)


def _write_frame(out: Path, name: str, frame, depth: np.ndarray, pseudo: np.ndarray) -> None:
    import cv2

    max_m = 65535 / DEPTH_SCALE  # farther is not representable: invalid (0) rather than clipped
    depth_png = np.where(depth <= max_m, np.rint(depth * DEPTH_SCALE), 0).astype(np.uint16)
    for path, img in (
        (out / "rgb" / f"{name}.png", cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR)),
        (out / "depth" / f"{name}.png", depth_png),
        (out / "mask" / f"{name}.png", frame.mask.astype(np.uint8) * 255),
    ):
        if not cv2.imwrite(str(path), img):
            raise OSError(f"{path}: could not write the image")
    np.save(out / "pseudo_depth" / f"{name}.npy", pseudo)


def _write_plys(out: Path, scene, movers, T_world_movers, cfg, rng) -> None:
    import open3d as o3d

    v, t, c = scene.mesh()
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v.astype(np.float64)), o3d.utility.Vector3iVector(t))
    mesh.vertex_colors = o3d.utility.Vector3dVector(c.astype(np.float64))
    if not o3d.io.write_triangle_mesh(str(out / "scene_static.ply"), mesh, write_ascii=False):
        raise OSError(f"{out / 'scene_static.ply'}: could not write the mesh")
    pts, cols = [np.zeros((0, 3))], [np.zeros((0, 3))]
    palette = np.array([[0.9, 0.2, 0.2], [0.2, 0.7, 0.2], [0.2, 0.3, 0.9], [0.9, 0.7, 0.1], [0.7, 0.2, 0.8]])
    for m, (model, T) in enumerate(zip(movers, T_world_movers)):
        p = sample_mover_surfaces(model, T, cfg.mover_points_per_frame, rng)
        pts.append(p)
        cols.append(np.tile(palette[m % len(palette)], (len(p), 1)))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.concatenate(pts)))
    pcd.colors = o3d.utility.Vector3dVector(np.concatenate(cols))
    if not o3d.io.write_point_cloud(str(out / "movers.ply"), pcd, write_ascii=False):
        raise OSError(f"{out / 'movers.ply'}: could not write the point cloud")


@dataclass
class SyntheticWorld:
    """Everything a sequence is rendered from (see ``build_world``)."""

    cfg: SynthConfig
    K: np.ndarray  # (3, 3)
    scene: StaticScene
    movers: list[MoverModel]
    times: np.ndarray  # (N,) seconds
    T_world_cam: np.ndarray  # (N, 4, 4)
    T_world_movers: list[np.ndarray]  # per mover (N, 4, 4)
    frame_rngs: tuple[np.random.Generator, np.random.Generator]  # RGB sensor noise, pseudo-depth
    ply_rng: np.random.Generator
    depth_rng: np.random.Generator  # the depth sensor model (its own stream: exact depth draws nothing)

    def renderer(self) -> Renderer:
        return Renderer(self.scene, self.movers, self.K, self.cfg)


def build_world(cfg: SynthConfig) -> SyntheticWorld:
    """Scene, movers and trajectories for ``cfg``. One seed is split into a stream per role, so the
    room and the camera path depend only on the seed and their own settings: the same seed with
    other ``movers`` (or ``frames``: a prefix) gives the same room seen along the same path."""
    cfg.validate()
    # spawn(7)'s first six children are spawn(6)'s: adding the depth stream changed no other stream
    scene_rng, camera_rng, mover_rng, noise_rng, pseudo_rng, ply_rng, depth_rng = np.random.default_rng(cfg.seed).spawn(7)
    scene = build_static_scene(cfg, scene_rng)
    T_world_cam = camera_trajectory(cfg, camera_rng)
    movers = [build_mover(cfg, mover_rng) for _ in range(cfg.movers)]
    T_world_movers = mover_trajectories(cfg, mover_rng, scene, movers, T_world_cam)
    return SyntheticWorld(
        cfg, intrinsics(cfg), scene, movers, frame_times(cfg), T_world_cam, T_world_movers, (noise_rng, pseudo_rng), ply_rng,
        depth_rng,
    )


def generate_sequence(
    out_dir: str | os.PathLike, cfg: SynthConfig | None = None, overwrite: bool = False, progress: bool = True
) -> Path:
    """Render ``cfg.frames`` frames of a synthetic dynamic room and write them to ``out_dir``.

    Deterministic for a given config (seed included): the same config gives byte-identical images.
    Random streams are split by role, so the room and camera path depend only on the seed and their
    own settings (not on ``frames`` or ``movers``). ``sequence.yaml`` is written last: a directory
    that has it holds a complete sequence. Returns the output directory.
    """
    import yaml
    from tqdm import tqdm

    from scvo_base.config import save_config
    from scvo_base.limits import check_image_size
    from sequences.trajectory import Trajectory, format_tum_line, write_tum_trajectory

    cfg = SynthConfig() if cfg is None else cfg
    check_image_size(cfg.width, cfg.height, "synth config: width/height")  # before anything is allocated
    cfg.validate()
    out = Path(out_dir)
    world = build_world(cfg)  # before touching OUT: an impossible config leaves it as it was
    _prepare(out, overwrite)
    save_config(cfg, out / "synth_config.yaml")
    K, scene, movers = world.K, world.scene, world.movers
    T_world_cam, T_world_movers, times = world.T_world_cam, world.T_world_movers, world.times
    noise_rng, pseudo_rng = world.frame_rngs
    renderer = world.renderer()

    names = [timestamp_name(t) for t in times]
    if len(set(names)) != len(names):
        raise ValueError(f"synth config: fps {cfg.fps} is too high for timestamps with 6 decimals")
    # PNG encoding and file writes (which release the GIL) overlap the next frame's rendering
    with ThreadPoolExecutor(max_workers=1) as pool:
        pending: deque = deque()
        for i in tqdm(range(cfg.frames), desc="synth", unit="frame", disable=not progress):
            frame = renderer.render_frame(T_world_cam[i], [T[i] for T in T_world_movers], noise_rng)
            pseudo = simulate_pseudo_depth(frame.depth, frame.surface, pseudo_rng, cfg)  # from the exact depth
            sensor = simulate_sensor_depth(frame.depth, frame.cos_incidence, K, world.depth_rng, cfg)
            pending.append(pool.submit(_write_frame, out, names[i], frame, sensor, pseudo))
            while len(pending) > 4:  # bounded: errors surface early and memory stays small
                pending.popleft().result()
        for f in pending:
            f.result()

    _write_plys(out, scene, movers, T_world_movers, cfg, world.ply_rng)
    lines = ["# synthetic movers: T_world_mover per frame and mover", "# timestamp mover_id tx ty tz qx qy qz qw"]
    for i, t in enumerate(times):
        for m, T in enumerate(T_world_movers):
            stamp, pose = format_tum_line(t, T[i]).split(" ", 1)
            lines.append(f"{stamp} {m} {pose.rstrip()}")
    _write_text(out / "movers.txt", "\n".join(lines) + "\n")
    write_tum_trajectory(out / "groundtruth.txt", Trajectory(times, T_world_cam), header="synthetic ground truth T_world_cam (scvo synth)")
    np.savetxt(out / "cam.txt", K, fmt="%.18e")
    _write_text(out / "rgb.txt", _file_list("color images (scvo synth)", names, "rgb", ".png"))
    _write_text(out / "depth.txt", _file_list("depth maps, metres x 5000, 0 = invalid (scvo synth)", names, "depth", ".png"))
    _write_text(out / "mask.txt", _file_list("moving-object masks, 255 = mover (scvo synth)", names, "mask", ".png"))
    descriptor = {
        "format": "tum",
        "depth_scale": DEPTH_SCALE,
        "masks": "mask.txt",
        "K": [[float(x) for x in row] for row in K],
        "fps": float(cfg.fps),
        "synthetic": True,
    }
    _write_text(out / "sequence.yaml", yaml.safe_dump(descriptor, sort_keys=False))
    return out
