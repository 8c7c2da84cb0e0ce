"""Back-end figures: pose graph (iSAM2 per-keyframe cost as the graph grows, final LM), TSDF fusion
(ms per frame, memory over 250 vs 500 frames), rerun logging cost, loop-closure descriptor and
query cost and precision, and the synthetic dynamic map with vs without the moving-object masks.

    .venv/bin/python benches/bench_backend.py                 # everything
    .venv/bin/python benches/bench_backend.py --only graph,tsdf
    .venv/bin/python benches/bench_backend.py --only synth --synth-dir /tmp/synth500  # reuse a sequence

Timings on a shared machine are noisy; figures are printed, not asserted.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # Open3D's OpenMP threads must not spin (2 shared cores)

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation
from tqdm import tqdm

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from vo.fusion import FusionConfig, TsdfFusion  # noqa: E402
from vo.loop_closure import LoopClosureConfig, LoopClosureDetector, thumbnail_descriptor  # noqa: E402
from vo.map_eval import evaluate_map  # noqa: E402
from vo.pose_graph import PoseGraph, PoseGraphConfig  # noqa: E402
from vo.rerun_log import RerunLogConfig, RerunLogger  # noqa: E402
from tests.se3_helpers import inv, se3  # noqa: E402  (one copy for tests and benches)

SHARED = Path(os.environ.get("SCVO_SHARED_DATA", REPO.parent / "shared" / "data"))


def rss_mb() -> tuple[float, float]:
    """(current RSS, peak RSS) of this process in MiB, from /proc/self/status."""
    vals = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(("VmRSS:", "VmHWM:")):
            k, v = line.split(":")
            vals[k] = float(v.split()[0]) / 1024
    return vals["VmRSS"], vals["VmHWM"]


# --- pose graph -------------------------------------------------------------------------------


def bench_graph(n: int = 1000, use_sim3: bool = False) -> None:
    rng = np.random.default_rng(0)
    # a camera circling a room (radius 2 m, 100 keyframes a lap): every lap revisits the last one
    gt = []
    for k in range(n):
        a = 2 * np.pi * k / 100
        gt.append(se3([0, a, 0], [2 * np.cos(a), 0.1 * np.sin(0.3 * k), 2 * np.sin(a)]))
    sr, st = 0.003, 0.01
    info = np.diag([1 / sr**2] * 3 + [1 / st**2] * 3)
    cfg = PoseGraphConfig(use_sim3=use_sim3)
    g = PoseGraph(cfg)
    est = gt[0]
    chain = [gt[0]]
    times, loops, loop_rows = [], 0, []
    for k in tqdm(range(n), desc=f"pose graph {'Sim3' if use_sim3 else 'SE3'}", unit="kf", leave=False):
        if k:
            meas = inv(gt[k - 1]) @ gt[k] @ se3(rng.normal(0, sr, 3), rng.normal(0, st, 3))
            est = g.T_world(k - 1) @ meas
            chain.append(chain[-1] @ meas)
        g.add_keyframe(k, est)
        if k:
            g.add_odometry(k - 1, k, meas, info)
        for back in (2, 3):  # covisibility edges to a few recent keyframes
            if k >= back:
                g.add_edge(k - back, k, inv(gt[k - back]) @ gt[k] @ se3(rng.normal(0, sr, 3), rng.normal(0, st, 3)), info / back, kind="covisibility")
        if k >= 100 and k % 25 == 0:  # a verified loop closure to the previous lap
            g.add_edge(k - 100, k, inv(gt[k - 100]) @ gt[k], info, kind="loop")
            loops += 1
            loop_rows.append(k)
        t0 = time.perf_counter()
        g.update()
        times.append(1000 * (time.perf_counter() - t0))
    times = np.array(times)
    t0 = time.perf_counter()
    g.optimize_full()
    lm_s = time.perf_counter() - t0
    pos = np.array([g.T_world(k)[:3, 3] for k in range(n)])
    ate = np.sqrt(np.mean(np.sum((pos - np.array(gt)[:, :3, 3]) ** 2, 1)))
    ate_chain = np.sqrt(np.mean(np.sum((np.array(chain)[:, :3, 3] - np.array(gt)[:, :3, 3]) ** 2, 1)))
    plain = np.ones(n, bool)
    plain[loop_rows] = False
    name = "Sim(3)" if use_sim3 else "SE(3)"
    print(f"pose graph {name}: {n} keyframes, {len(g.edges)} edges ({loops} loops)")
    for lo, hi in [(0, 100), (400, 500), (900, 1000)]:
        if hi <= n:
            w = times[lo:hi][plain[lo:hi]]
            wl = times[lo:hi][~plain[lo:hi]]
            loop_txt = f"; with a loop closure: median {np.median(wl):6.2f} ms" if len(wl) else ""
            print(f"  iSAM2 update, keyframes {lo:4d}-{hi:4d}: median {np.median(w):6.2f} ms, mean {w.mean():6.2f} ms{loop_txt}")
    print(f"  final batch LM over all factors: {lm_s:.2f} s; ATE {100 * ate:.2f} cm (chained odometry {100 * ate_chain:.2f} cm)")


# --- TSDF -------------------------------------------------------------------------------------


def _room_scene():
    import open3d as o3d

    parts = []
    room = o3d.geometry.TriangleMesh.create_box(6.0, 2.8, 5.0)
    room.translate([-3.0, -1.4, -2.5])
    parts.append(room)
    for size, centre in [((0.8, 0.8, 1.2), (1.8, 1.0, 1.2)), ((1.2, 0.7, 0.6), (-1.5, 1.05, -1.4)), ((0.5, 1.8, 0.5), (0.0, 0.5, 2.0))]:
        b = o3d.geometry.TriangleMesh.create_box(*size)
        b.translate(np.asarray(centre) - np.asarray(size) / 2)
        parts.append(b)
    scene = o3d.t.geometry.RaycastingScene()
    for m in parts:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    return scene


def _render(scene, K, T_world_cam, w, h):
    import open3d as o3d
    import open3d.core as o3c

    K_o3d = K.copy()
    K_o3d[:2, 2] += 0.5  # Open3D's rays go through pixel i + 0.5; ours through i
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(o3c.Tensor(K_o3d), o3c.Tensor(inv(T_world_cam)), w, h)
    t = scene.cast_rays(rays)["t_hit"].numpy()
    return np.where(np.isfinite(t), t, 0).astype(np.float32)


def _orbit(k: int, per_lap: int) -> np.ndarray:
    """Camera on a circle in the room looking outwards and slightly down, one lap per ``per_lap``."""
    a = 2 * np.pi * k / per_lap
    R = Rotation.from_euler("yx", [a, -0.15]).as_matrix()
    return se3(Rotation.from_matrix(R).as_rotvec(), [0.8 * np.sin(a), 0.1 * np.sin(3 * a), 0.8 * np.cos(a)])


def bench_tsdf(frames: int = 500) -> None:
    w, h = 320, 256
    K = np.array([[260.0, 0, 158.3], [0, 258.0, 129.1], [0, 0, 1]])
    scene = _room_scene()
    fusion = TsdfFusion(FusionConfig(voxel_size=0.02, depth_max=5.0))
    img = np.full((h, w, 3), 128, np.uint8)
    times, marks = [], {}
    for k in tqdm(range(frames), desc="tsdf", unit="frame", leave=False):
        T = _orbit(k, 250)
        depth = _render(scene, K, T, w, h)
        t0 = time.perf_counter()
        fusion.integrate(img, depth, K, T)
        times.append(1000 * (time.perf_counter() - t0))
        if k + 1 in (250, 500):
            marks[k + 1] = (*rss_mb(), fusion.num_blocks, fusion.capacity_bytes / 2**20)
    t0 = time.perf_counter()
    mesh = fusion.extract_mesh()
    mesh_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    cloud = fusion.extract_point_cloud()
    cloud_s = time.perf_counter() - t0
    times = np.array(times)
    print(f"TSDF fusion, {w}x{h}, voxel 2 cm, camera lapping a 6x2.8x5 m room every 250 frames:")
    print(f"  integrate: median {np.median(times):.1f} ms, mean {times.mean():.1f} ms per frame")
    for n, (rss, hwm, blocks, cap) in marks.items():
        print(f"  after {n} frames: RSS {rss:.0f} MiB, peak RSS {hwm:.0f} MiB, {blocks} blocks, block storage {cap:.0f} MiB")
    print(f"  extract mesh {mesh_s:.2f} s ({len(mesh.vertices)} vertices), point cloud {cloud_s:.2f} s ({len(cloud.points)} points)")


# --- rerun ------------------------------------------------------------------------------------


def bench_rerun(frames: int = 200) -> None:
    w, h = 320, 256
    K = np.array([[260.0, 0, 158.3], [0, 258.0, 129.1], [0, 0, 1]])
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 4, (h, w)).astype(np.float32)
    mask = rng.random((h, w)) < 0.1
    with tempfile.TemporaryDirectory() as tmp:
        for label, cfg in [
            ("image every frame, depth+mask every 5th, half size", RerunLogConfig()),
            ("image, depth and mask every frame, full size", RerunLogConfig(depth_every=1, image_scale=1.0)),
        ]:
            path = Path(tmp) / "bench.rrd"
            log = RerunLogger("save", path, cfg=cfg)
            traj = np.zeros((0, 3))
            times = []
            for k in range(frames):
                T = _orbit(k, 250)
                traj = np.vstack([traj, T[:3, 3]])
                t0 = time.perf_counter()
                log.set_frame(k, k / 30)
                log.log_frame(img, K, T, depth_m=depth, mask=mask)
                log.log_timings({"align": 5.0, "fusion": 8.0})
                if log.trajectory_due():
                    log.log_trajectory("estimated", traj)
                times.append(1000 * (time.perf_counter() - t0))
            t0 = time.perf_counter()
            log.close()
            close_s = time.perf_counter() - t0
            times = np.array(times)
            print(f"rerun save ({label}): median {np.median(times):.2f} ms, mean {times.mean():.2f} ms per frame; "
                  f"close/flush {close_s:.2f} s; {path.stat().st_size / 2**20:.1f} MiB for {frames} frames")


# --- loop closure -----------------------------------------------------------------------------


def bench_loop() -> None:
    import cv2

    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    t0 = time.perf_counter()
    for _ in range(50):
        d = thumbnail_descriptor(img)
    print(f"loop closure: fallback descriptor {1000 * (time.perf_counter() - t0) / 50:.2f} ms per 640x480 image (D={d.size})")
    for n, dim in [(1000, d.size), (10000, d.size), (10000, 512)]:
        det = LoopClosureDetector()
        for k in range(n):
            v = rng.normal(size=dim).astype(np.float32)
            det.add(k, v / np.linalg.norm(v))
        q = rng.normal(size=dim).astype(np.float32)
        t0 = time.perf_counter()
        for _ in range(50):
            det.query(q, n)
        print(f"  query against {n} keyframes, D={dim}: {1000 * (time.perf_counter() - t0) / 50:.2f} ms")

    root = SHARED / "7scenes_redkitchen_0-499"
    if not root.is_dir():
        print("  (7-Scenes excerpt not found: precision skipped)")
        return
    from sequences.trajectory import read_tum_trajectory

    gt = read_tum_trajectory(root / "groundtruth.txt")
    names = [l.split()[1] for l in (root / "rgb.txt").read_text().splitlines() if l.strip() and not l.startswith("#")]
    descs = np.stack([thumbnail_descriptor(cv2.imread(str(root / n))[:, :, ::-1]) for n in tqdm(names, desc="7-Scenes", leave=False)])
    p, z = gt.positions, gt.T_world_cam[:, :3, 2]
    dist = np.linalg.norm(p[:, None] - p[None], axis=-1)
    angle = np.degrees(np.arccos(np.clip(z @ z.T, -1, 1)))
    print("  7-Scenes redkitchen 0-499, top-1 candidate precision of the fallback descriptor")
    print("  (queries with a same-place frame at least `gap` frames earlier; database = those earlier frames):")
    for gap in (30, 60, 100):
        for radius in (0.3, 0.5):
            same = (dist < radius) & (angle < 30)
            det = LoopClosureDetector(LoopClosureConfig(min_gap_keyframes=gap, min_gap_seconds=0, similarity_threshold=-1, top_k=1))
            hits, chance = [], []
            for k in range(len(names)):
                if k > gap and same[k, : k - gap].any():
                    (cand, _), = det.query(descs[k], k)
                    hits.append(same[k, cand])
                    chance.append(same[k, : k - gap].mean())
                det.add(k, descs[k])
            print(f"    gap {gap:3d} frames, same place = within {radius} m and 30 deg: precision {np.mean(hits):.3f} "
                  f"over {len(hits)} queries (chance {np.mean(chance):.3f})")


# --- synthetic dynamic map --------------------------------------------------------------------


def bench_synth(synth_dir: str | None, frames: int = 500, keyframe_every: int = 5) -> None:
    import cv2

    tmp = None
    if synth_dir and (Path(synth_dir) / "sequence.yaml").is_file():
        root = Path(synth_dir)
    else:
        from sequences.synth.config import SynthConfig
        from sequences.synth.generate import generate_sequence

        if synth_dir:
            root = Path(synth_dir)
        else:
            tmp = tempfile.TemporaryDirectory()
            root = Path(tmp.name) / "synth"
        print(f"generating a {frames}-frame synthetic dynamic sequence in {root} ...")
        # the camera turns steadily (20 deg/s) so that 500 frames see most of the room
        generate_sequence(root, SynthConfig(frames=frames, camera_yaw_drift_deg_s=20.0), overwrite=True)
    from sequences.trajectory import read_tum_trajectory

    K = np.loadtxt(root / "cam.txt")
    gt = read_tum_trajectory(root / "groundtruth.txt")
    rgb = [l.split()[1] for l in (root / "rgb.txt").read_text().splitlines() if l.strip() and not l.startswith("#")]
    dep = [l.split()[1] for l in (root / "depth.txt").read_text().splitlines() if l.strip() and not l.startswith("#")]
    msk = [l.split()[1] for l in (root / "mask.txt").read_text().splitlines() if l.strip() and not l.startswith("#")]
    n = min(frames, len(rgb))
    print(f"synthetic dynamic sequence: {n} frames, keyframes every {keyframe_every}th, ground-truth poses and depth, "
          f"voxel 2 cm; reference {root / 'scene_static.ply'}")
    results = {}
    for use_mask in (True, False):
        fusion = TsdfFusion(FusionConfig(voxel_size=0.02, depth_max=6.0))
        mem = {}
        mover_px = 0
        for i in tqdm(range(0, n), desc=f"fuse {'masked' if use_mask else 'unmasked'}", leave=False):
            if i % keyframe_every == 0:
                img = cv2.imread(str(root / rgb[i]))[:, :, ::-1]
                depth = cv2.imread(str(root / dep[i]), cv2.IMREAD_UNCHANGED).astype(np.float32) / 5000.0
                mask = cv2.imread(str(root / msk[i]), cv2.IMREAD_UNCHANGED) > 127
                mover_px += int(mask.sum())
                fusion.integrate(img, depth, K, gt.T_world_cam[i], exclude_mask=mask if use_mask else None)
            if i + 1 in (250, 500):
                mem[i + 1] = (*rss_mb(), fusion.num_blocks)
        mesh = fusion.extract_mesh()
        m = evaluate_map(mesh, root / "scene_static.ply", movers=root / "movers.ply", threshold=0.05)
        results[use_mask] = m
        print(f"  {'with   ' if use_mask else 'without'} masks: {m.summary()}")
        for k, (rss, hwm, blocks) in mem.items():
            print(f"      after {k} frames: RSS {rss:.0f} MiB, peak {hwm:.0f} MiB, {blocks} blocks")
        if use_mask:
            print(f"      mover pixels excluded: {mover_px} over {len(range(0, n, keyframe_every))} keyframes")
    if tmp is not None:
        tmp.cleanup()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", default="graph,tsdf,rerun,loop,synth", help="comma-separated sections")
    ap.add_argument("--keyframes", type=int, default=1000, help="pose-graph size")
    ap.add_argument("--synth-dir", default=None, help="reuse (or write) the synthetic sequence here")
    ap.add_argument("--synth-frames", type=int, default=500)
    args = ap.parse_args(argv)
    only = set(args.only.split(","))
    print(f"(shared 2-core machine: timings are noisy; load average {os.getloadavg()[0]:.1f})")
    if "graph" in only:
        bench_graph(args.keyframes, use_sim3=False)
        bench_graph(args.keyframes, use_sim3=True)
    if "tsdf" in only:
        bench_tsdf()
    if "rerun" in only:
        bench_rerun()
    if "loop" in only:
        bench_loop()
    if "synth" in only:
        bench_synth(args.synth_dir, args.synth_frames)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
