"""End-to-end checks of `scvo synth` output: layout, exact geometry, masks, maps, determinism, CLI.

One small sequence (24 frames at 128x96) is generated once for the module; the geometric checks
re-derive everything from the written files (cam.txt, groundtruth.txt, depth PNGs, movers.txt) and
compare against independent computations (numpy, depth.geometry, a fresh Open3D ray cast).
"""

from __future__ import annotations

import dataclasses
import filecmp
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import yaml
from scipy.spatial import cKDTree

from depth import geometry
from scvo_base.config import load_config
from sequences.synth import DEPTH_SCALE, SynthConfig, build_world, generate_sequence
from sequences.trajectory import poses_from_tum_rows, read_tum_trajectory
from se3_helpers import se3_deg

# the generator's geometry is checked on exact depth (the sensor model: test_synth_sensor.py)
CFG = SynthConfig(frames=24, width=128, height=96, movers=2, seed=1, depth_model="exact")


@dataclasses.dataclass
class Written:
    root: Path
    names: list[str]
    K: np.ndarray
    T_world_cam: np.ndarray
    depth: list[np.ndarray]  # metres
    mask: list[np.ndarray]  # bool
    gray: list[np.ndarray]  # float32


def read_list(path: Path) -> list[tuple[str, str]]:
    rows = []
    for line in path.read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        stamp, rel = line.split()
        rows.append((stamp, rel))
    return rows


@pytest.fixture(scope="module")
def seq(tmp_path_factory) -> Written:
    root = generate_sequence(tmp_path_factory.mktemp("synth") / "seq", CFG, progress=False)
    rows = read_list(root / "rgb.txt")
    names = [s for s, _ in rows]
    return Written(
        root=root,
        names=names,
        K=np.loadtxt(root / "cam.txt"),
        T_world_cam=read_tum_trajectory(root / "groundtruth.txt").T_world_cam,
        depth=[cv2.imread(str(root / "depth" / f"{n}.png"), cv2.IMREAD_UNCHANGED) / DEPTH_SCALE for n in names],
        mask=[cv2.imread(str(root / "mask" / f"{n}.png"), cv2.IMREAD_UNCHANGED) > 127 for n in names],
        gray=[cv2.imread(str(root / rel), cv2.IMREAD_GRAYSCALE).astype(np.float32) for _, rel in rows],
    )


# --- layout -----------------------------------------------------------------------------------


def test_layout_files_exist_and_counts_agree(seq):
    root = seq.root
    for name in ("rgb.txt", "depth.txt", "mask.txt", "groundtruth.txt", "cam.txt", "sequence.yaml",
                 "scene_static.ply", "movers.ply", "movers.txt", "synth_config.yaml"):
        assert (root / name).is_file(), name
    n = CFG.frames
    assert len(seq.names) == n
    expected = [f"{CFG.start_time + i / CFG.fps:.6f}" for i in range(n)]
    assert seq.names == expected
    for folder, lst, ext in (("rgb", "rgb.txt", ".png"), ("depth", "depth.txt", ".png"), ("mask", "mask.txt", ".png")):
        rows = read_list(root / lst)
        assert [s for s, _ in rows] == expected
        assert [r for _, r in rows] == [f"{folder}/{s}{ext}" for s in expected]
        assert sorted(p.name for p in (root / folder).iterdir()) == sorted(f"{s}{ext}" for s in expected)
    assert sorted(p.name for p in (root / "pseudo_depth").iterdir()) == sorted(f"{s}.npy" for s in expected)
    gt_lines = [l.split()[0] for l in (root / "groundtruth.txt").read_text().splitlines() if not l.startswith("#")]
    assert gt_lines == expected  # same timestamp strings, so association is exact
    assert len(read_list(root / "rgb.txt")[0]) == 2


def test_image_formats(seq):
    n = seq.names[3]
    rgb = cv2.imread(str(seq.root / "rgb" / f"{n}.png"), cv2.IMREAD_UNCHANGED)
    depth = cv2.imread(str(seq.root / "depth" / f"{n}.png"), cv2.IMREAD_UNCHANGED)
    mask = cv2.imread(str(seq.root / "mask" / f"{n}.png"), cv2.IMREAD_UNCHANGED)
    pseudo = np.load(seq.root / "pseudo_depth" / f"{n}.npy")
    assert rgb.shape == (CFG.height, CFG.width, 3) and rgb.dtype == np.uint8
    assert depth.shape == (CFG.height, CFG.width) and depth.dtype == np.uint16
    assert mask.shape == (CFG.height, CFG.width) and mask.dtype == np.uint8
    assert set(np.unique(mask)) <= {0, 255}
    assert pseudo.shape == (CFG.height, CFG.width) and pseudo.dtype == np.float32
    # a closed room: every ray hits something, at indoor distances
    assert depth.min() > 0 and 0.3 < depth.max() / DEPTH_SCALE < 10


def test_sequence_yaml_cam_and_config(seq):
    desc = yaml.safe_load((seq.root / "sequence.yaml").read_text())
    assert set(desc) == {"format", "depth_scale", "masks", "K", "fps", "synthetic"}
    assert desc["format"] == "tum" and desc["depth_scale"] == 5000 and desc["masks"] == "mask.txt"
    assert desc["fps"] == 30 and desc["synthetic"] is True
    np.testing.assert_allclose(np.array(desc["K"]), seq.K, rtol=1e-12)
    K = seq.K
    # square pixels, the configured field of view, and an off-centre principal point
    assert K[0, 0] == pytest.approx(K[1, 1])
    assert 2 * np.degrees(np.arctan(CFG.width / 2 / K[0, 0])) == pytest.approx(CFG.fov_deg)
    assert K[0, 2] != pytest.approx((CFG.width - 1) / 2) and K[1, 2] != pytest.approx((CFG.height - 1) / 2)
    assert load_config(SynthConfig, seq.root / "synth_config.yaml") == CFG


# --- geometry: depth and poses reproject consistently -------------------------------------------


def _bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray):
    """Bilinear sample and the 4 neighbours (4, N) of img at (u, v) inside [0, W-1) x [0, H-1)."""
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    a, b = u - u0, v - v0
    nb = np.stack([img[v0, u0], img[v0, u0 + 1], img[v0 + 1, u0], img[v0 + 1, u0 + 1]])
    w = np.stack([(1 - a) * (1 - b), a * (1 - b), (1 - a) * b, a * b])
    return (nb * w).sum(0), nb


def _consistency(seq: Written, i: int, j: int, dT=np.eye(4), K_proj=None, movers=False, tol=0.003):
    """Warp frame i's static (or mover) pixels into frame j with GT depth and pose; return the
    fraction whose predicted z matches frame j's depth within ``tol`` (over decidable pixels), the
    mean photometric error and the number of pixels checked.

    Inverse depth is interpolated (it is affine in the image over a plane); pixels landing on a
    depth edge or a mover in j (where interpolation is meaningless) are left out, which is
    what "non-occluded" can mean without the answer.
    """
    K = seq.K
    K_proj = K if K_proj is None else K_proj
    h, w = seq.depth[i].shape
    vv, uu = np.mgrid[0:h, 0:w]
    sel = (seq.depth[i] > 0) & (seq.mask[i] if movers else ~seq.mask[i])
    z = seq.depth[i][sel]
    p_i = (np.linalg.inv(K) @ np.stack([uu[sel], vv[sel], np.ones(sel.sum())])) * z
    T_j_i = np.linalg.inv(seq.T_world_cam[j]) @ seq.T_world_cam[i] @ dT
    p_j = T_j_i[:3, :3] @ p_i + T_j_i[:3, 3:]
    pix = K_proj @ p_j
    u, v = pix[0] / pix[2], pix[1] / pix[2]
    inside = (p_j[2] > 0.05) & (u >= 0) & (u < w - 1) & (v >= 0) & (v < h - 1)
    inv_j = 1.0 / seq.depth[j]
    inv, _ = _bilinear(inv_j, u[inside], v[inside])
    _, dnb = _bilinear(seq.depth[j], u[inside], v[inside])
    edge = dnb.max(0) > 1.03 * dnb.min(0)
    if not movers:
        _, mnb = _bilinear(seq.mask[j].astype(float), u[inside], v[inside])
        edge |= mnb.max(0) > 0
    err = np.abs(1.0 / inv - p_j[2][inside])[~edge]
    photo, _ = _bilinear(seq.gray[j], u[inside], v[inside])
    photo_err = np.abs(photo - seq.gray[i][sel][inside])[~edge]
    return float((err < tol).mean()), float(photo_err.mean()), int((~edge).sum())


def _perturbation(t=(0, 0, 0), rot_deg=(0, 0, 0)) -> np.ndarray:
    return se3_deg(rot_deg, t)


@pytest.mark.parametrize("gap", [1, 4, 12])
def test_static_pixels_reproject_onto_the_same_surface(seq, gap):
    for i in (0, 5, 10):
        j = i + gap
        good, _, n = _consistency(seq, i, j)
        assert n > 0.5 * CFG.width * CFG.height  # most of the image is decidable
        assert good >= 0.95, (i, j, good)


def test_reprojection_fails_for_wrong_poses_or_intrinsics(seq):
    good, _, _ = _consistency(seq, 2, 8)
    assert good >= 0.95
    # 1 cm along the optical axis, 0.5 degrees, and K half a pixel off: each breaks the agreement
    for dT in (_perturbation(t=(0, 0, 0.01)), _perturbation(rot_deg=(0, 0.5, 0)), _perturbation(rot_deg=(0.5, 0, 0))):
        bad, _, _ = _consistency(seq, 2, 8, dT=dT)
        assert bad < 0.6, bad
    K_half = seq.K.copy()
    K_half[:2, 2] += 0.5
    bad, _, _ = _consistency(seq, 2, 8, K_proj=K_half)
    assert bad < 0.6, bad
    # and the inverse pose (T_i_j instead of T_j_i) is wrong too
    T_wc = seq.T_world_cam.copy()
    flipped = dataclasses.replace(seq, T_world_cam=np.linalg.inv(T_wc))
    bad, _, _ = _consistency(flipped, 2, 8)
    assert bad < 0.6, bad


def test_depth_geometry_reproject_agrees(seq):
    """The same check through depth.geometry (torch): the project's conventions and the generator's agree."""
    i, j = 3, 9
    dt = torch.float64
    K = torch.tensor(seq.K, dtype=dt)
    depth_i = torch.tensor(seq.depth[i], dtype=dt)[None, None]
    inv_depth_j = 1.0 / torch.tensor(seq.depth[j], dtype=dt)[None, None]
    T_j_i = torch.tensor(np.linalg.inv(seq.T_world_cam[j]) @ seq.T_world_cam[i], dtype=dt)

    def agreement(T):
        r = geometry.reproject(depth_i, T, K)
        z_sampled = 1.0 / geometry.sample(inv_depth_j, r.grid)
        mask_j = geometry.sample(torch.tensor(seq.mask[j], dtype=dt)[None, None], r.grid)
        ok = (r.valid > 0) & torch.tensor(~seq.mask[i])[None, None] & (mask_j == 0)
        err = (z_sampled - r.depth_in_ref).abs()[ok]
        return float((err < 0.003).double().mean()), int(ok.sum())

    good, n = agreement(T_j_i)
    assert n > 0.5 * CFG.width * CFG.height
    assert good >= 0.95
    # reproject's T_ref_tgt convention: passing the inverse (T_tgt_ref) must fail
    bad, _ = agreement(geometry.invert_pose(T_j_i))
    assert bad < 0.6
    # and inverse_warp synthesises frame i from frame j where the static scene is seen
    img_j = torch.tensor(seq.gray[j], dtype=dt)[None, None]
    warped, valid = geometry.inverse_warp(img_j, depth_i, T_j_i, K)
    static = (valid[0, 0] > 0) & torch.tensor(~seq.mask[i])
    err = (warped[0, 0] - torch.tensor(seq.gray[i], dtype=dt)).abs()[static]
    assert float(err.median()) < 3.0  # grey levels, with sensor noise of 1 level in both images


def test_brightness_constancy_and_alignment_signal(seq):
    """Static surfaces keep their brightness across views, and the photometric error grows with
    pose error: direct alignment has a signal to follow."""
    errs = {}
    for name, dT in {
        "gt": np.eye(4),
        "1cm": _perturbation(t=(0.01, 0, 0)),
        "3cm": _perturbation(t=(0.03, 0, 0)),
        "0.3deg": _perturbation(rot_deg=(0, 0.3, 0)),
        "1deg": _perturbation(rot_deg=(0, 1.0, 0)),
    }.items():
        errs[name] = np.mean([_consistency(seq, i, i + 3, dT=dT)[1] for i in (0, 8, 16)])
    noise_floor = 2 / np.sqrt(np.pi) * CFG.rgb_noise_std  # E|n1 - n2| for two noisy images
    # the rest: 8-bit rounding and bilinear interpolation of texture detail near the pixel scale
    assert errs["gt"] < noise_floor + 1.5, errs
    assert errs["gt"] < errs["1cm"] < errs["3cm"], errs
    assert errs["gt"] < errs["0.3deg"] < errs["1deg"], errs
    # 1 cm sideways at ~3 m is a third of a pixel here, 0.3 degrees half a pixel
    assert errs["1cm"] > 1.25 * errs["gt"] and errs["0.3deg"] > 1.8 * errs["gt"], errs


def test_texture_has_gradient_everywhere(seq):
    for g in seq.gray[::6]:
        gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) / 8
        gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3) / 8
        mag = np.hypot(gx, gy)
        assert mag.mean() > 4.0  # grey levels per pixel (the sensor noise alone gives ~0.4)
        # detail is spread over the image, not only at object edges: most 16x16 tiles have texture
        tiles = mag[: g.shape[0] // 16 * 16, : g.shape[1] // 16 * 16].reshape(g.shape[0] // 16, 16, -1, 16)
        assert (tiles.mean(axis=(1, 3)) > 2.0).mean() > 0.9


# --- masks mark exactly the movers, which really move --------------------------------------------


def _mover_mesh(world, m):
    vs, ts, n = [], [], 0
    for s in world.movers[m].surfaces:
        vs.append(s.vertices)
        ts.append(s.triangles + n)
        n += len(s.vertices)
    return np.concatenate(vs).astype(np.float64), np.concatenate(ts)


def test_mask_is_where_a_mover_is_the_nearest_surface(seq):
    """An independent ray cast of static mesh (scene_static.ply) + movers placed with movers.txt."""
    import open3d as o3d

    world = build_world(CFG)
    static = o3d.io.read_triangle_mesh(str(seq.root / "scene_static.ply"))
    rows = np.loadtxt(seq.root / "movers.txt", comments="#")
    assert rows.shape == (CFG.frames * CFG.movers, 9)
    h, w = CFG.height, CFG.width
    vv, uu = np.mgrid[0:h, 0:w]
    rays_cam = np.stack([uu.ravel(), vv.ravel(), np.ones(h * w)], 1) @ np.linalg.inv(seq.K).T
    frames_with_movers = 0
    for i in range(0, CFG.frames, 5):
        rs = o3d.t.geometry.RaycastingScene()
        rs.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(static))
        mover_ids = []
        for m in range(CFG.movers):
            row = rows[(rows[:, 0] == float(seq.names[i])) & (rows[:, 1] == m)]
            T_wm = poses_from_tum_rows(row[:, 2:])[0]
            v, t = _mover_mesh(world, m)
            mover_ids.append(rs.add_triangles((v @ T_wm[:3, :3].T + T_wm[:3, 3]).astype(np.float32), t.astype(np.uint32)))
        T = seq.T_world_cam[i]
        d = rays_cam @ T[:3, :3].T
        rays = np.concatenate([np.broadcast_to(T[:3, 3], d.shape), d], 1).astype(np.float32)
        ans = rs.cast_rays(o3d.core.Tensor(rays))
        gid = ans["geometry_ids"].numpy().reshape(h, w)
        expected = np.isin(gid, mover_ids)
        assert (expected != seq.mask[i]).mean() < 0.002  # float32 ties at silhouettes at most
        np.testing.assert_allclose(ans["t_hit"].numpy().reshape(h, w), seq.depth[i], atol=2e-4)
        frames_with_movers += expected.any()
    assert frames_with_movers >= 3


def test_masks_mark_real_motion(seq):
    """Masked pixels are not explained by the camera motion (the movers move), static ones are."""
    frames = [i for i in range(CFG.frames - 6) if seq.mask[i].sum() > 50]
    assert len(frames) >= 5
    for i in frames[:4]:
        good_mover, _, n = _consistency(seq, i, i + 6, movers=True, tol=0.01)
        assert n > 0 and good_mover < 0.5, good_mover
    fractions = np.array([m.mean() for m in seq.mask])
    assert fractions.max() < 0.5  # movers never cover most of the image


def test_movers_stand_on_the_floor_and_move_independently(seq):
    rows = np.loadtxt(seq.root / "movers.txt", comments="#")
    for m in range(CFG.movers):
        T = poses_from_tum_rows(rows[rows[:, 1] == m][:, 2:])
        assert np.allclose(T[:, 2, 3], 0) and np.allclose(T[:, :3, 2], [0, 0, 1], atol=1e-9)  # upright on z = 0
        speed = np.linalg.norm(np.diff(T[:, :2, 3], axis=0), axis=1) * CFG.fps
        assert 0.3 < speed.mean() < 1.6
        # its motion relative to the camera is not zero: it is not carried along with the camera
        rel = np.einsum("nij,njk->nik", np.linalg.inv(seq.T_world_cam), T)[:, :3, 3]
        assert np.linalg.norm(rel[-1] - rel[0]) > 0.1


# --- maps: static mesh and movers' swept surface --------------------------------------------------


def _world_points(seq, i, sel):
    h, w = seq.depth[i].shape
    vv, uu = np.mgrid[0:h, 0:w]
    z = seq.depth[i][sel]
    p = (np.linalg.inv(seq.K) @ np.stack([uu[sel], vv[sel], np.ones(sel.sum())])) * z
    T = seq.T_world_cam[i]
    return (T[:3, :3] @ p + T[:3, 3:]).T


def test_static_mesh_matches_static_depth(seq):
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(seq.root / "scene_static.ply"))
    assert len(mesh.triangles) > 100
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    for i in (0, 11, 23):
        static = _world_points(seq, i, (seq.depth[i] > 0) & ~seq.mask[i])
        dist = rs.compute_distance(o3d.core.Tensor(static.astype(np.float32))).numpy()
        assert dist.max() < 0.01 and np.median(dist) < 0.001
        if seq.mask[i].any():  # mover pixels are off the static mesh
            mover = _world_points(seq, i, seq.mask[i])
            assert np.median(rs.compute_distance(o3d.core.Tensor(mover.astype(np.float32))).numpy()) > 0.2


def test_movers_ply_and_poses_lie_where_the_masks_are(seq):
    import open3d as o3d

    pts = np.asarray(o3d.io.read_point_cloud(str(seq.root / "movers.ply")).points)
    assert len(pts) == CFG.frames * CFG.movers * CFG.mover_points_per_frame
    tree = cKDTree(pts)
    rows = np.loadtxt(seq.root / "movers.txt", comments="#")
    w, d, h = CFG.mover_size
    for i in range(0, CFG.frames, 4):
        if not seq.mask[i].any():
            continue
        masked = _world_points(seq, i, seq.mask[i])
        near, _ = tree.query(masked)
        assert np.quantile(near, 0.95) < 0.1  # on the swept surface
        # in the body frame of one of the movers (movers.txt), inside its bounding box
        inside = np.zeros(len(masked), bool)
        for m in range(CFG.movers):
            row = rows[(rows[:, 0] == float(seq.names[i])) & (rows[:, 1] == m)]
            T_mw = np.linalg.inv(poses_from_tum_rows(row[:, 2:])[0])
            b = masked @ T_mw[:3, :3].T + T_mw[:3, 3]
            inside |= (np.abs(b[:, 0]) <= d / 2 + 0.005) & (np.abs(b[:, 1]) <= w / 2 + 0.005) & (b[:, 2] > -0.005) & (b[:, 2] <= h + 0.005)
        assert inside.all()
        static = _world_points(seq, i, ~seq.mask[i])
        near_static, _ = tree.query(static[::7])
        assert np.median(near_static) > 0.3  # the static scene is far from every mover sample


# --- determinism -----------------------------------------------------------------------------


def test_same_seed_gives_identical_files_and_other_seeds_differ(tmp_path):
    cfg = SynthConfig(frames=4, width=64, height=48, movers=2, seed=7)
    a = generate_sequence(tmp_path / "a", cfg, progress=False)
    b = generate_sequence(tmp_path / "b", cfg, progress=False)
    c = generate_sequence(tmp_path / "c", dataclasses.replace(cfg, seed=8), progress=False)
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert len(files) == 4 * 4 + 10
    for rel in files:
        assert filecmp.cmp(a / rel, b / rel, shallow=False), rel
    for rel in ("rgb", "depth", "mask", "pseudo_depth"):
        first = sorted((a / rel).iterdir())[0].name
        if rel == "mask" and not cv2.imread(str(a / rel / first), 0).any():
            continue
        assert not filecmp.cmp(a / rel / first, c / rel / first, shallow=False), rel
    assert (a / "groundtruth.txt").read_text() != (c / "groundtruth.txt").read_text()


def test_refuses_to_overwrite(tmp_path):
    cfg = SynthConfig(frames=3, width=32, height=24, movers=1)
    out = generate_sequence(tmp_path / "s", cfg, progress=False)
    (out / "rgb" / "stale.png").write_bytes(b"x")
    with pytest.raises(FileExistsError, match="not empty"):
        generate_sequence(out, cfg, progress=False)
    generate_sequence(out, cfg, overwrite=True, progress=False)
    assert not (out / "rgb" / "stale.png").exists()
    other = tmp_path / "real"
    other.mkdir()
    (other / "rgb.txt").write_text("# someone's data\n")
    with pytest.raises(FileExistsError, match="not a synthetic sequence"):
        generate_sequence(other, cfg, overwrite=True, progress=False)
    assert (other / "rgb.txt").exists()


# --- the reader opens it ----------------------------------------------------------------------


def test_open_sequence_reads_the_output(seq):
    sequences = pytest.importorskip("sequences.open")
    s = sequences.open_sequence(seq.root)
    assert len(s) == CFG.frames
    assert s.has_depth and s.has_masks
    np.testing.assert_allclose(s.K, seq.K)
    np.testing.assert_allclose(s.gt_poses, seq.T_world_cam, atol=1e-8)
    f = s[5]
    assert f.image.shape == (CFG.height, CFG.width, 3)
    np.testing.assert_allclose(f.depth, seq.depth[5], atol=1e-6)
    np.testing.assert_array_equal(f.mask, seq.mask[5])
    np.testing.assert_allclose(f.T_world_cam, seq.T_world_cam[5], atol=1e-8)


# --- CLI ---------------------------------------------------------------------------------------


def test_cli_writes_the_layout(tmp_path, capsys):
    from scvo.cli import main

    out = tmp_path / "cli"
    rc = main(["synth", str(out), "--frames", "3", "--size", "48x32", "--movers", "1", "--seed", "4", "--fps", "15", "--quiet"])
    assert rc == 0
    assert "wrote 3 frames 48x32" in capsys.readouterr().out
    cfg = load_config(SynthConfig, out / "synth_config.yaml")
    assert (cfg.frames, cfg.width, cfg.height, cfg.movers, cfg.seed, cfg.fps) == (3, 48, 32, 1, 4, 15.0)
    assert [s for s, _ in read_list(out / "rgb.txt")] == ["0.000000", "0.066667", "0.133333"]
    assert cv2.imread(str(out / "rgb" / "0.066667.png")).shape == (32, 48, 3)
    # --config reads a SynthConfig; options still override it
    rc = main(["synth", str(tmp_path / "again"), "--config", str(out / "synth_config.yaml"), "--seed", "5", "--quiet"])
    assert rc == 0
    assert load_config(SynthConfig, tmp_path / "again" / "synth_config.yaml") == dataclasses.replace(cfg, seed=5)
    assert (cfg.depth_model, cfg.pseudo_model) == ("sensor", "network")  # realism models on by default ...
    rc = main(["synth", str(tmp_path / "exact"), "--frames", "3", "--size", "32x24", "--exact-depth", "--exact-teacher",
               "--quiet"])
    assert rc == 0  # ... the exact versions one flag away
    exact = load_config(SynthConfig, tmp_path / "exact" / "synth_config.yaml")
    assert (exact.depth_model, exact.pseudo_model) == ("exact", "exact")


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--frames", "2"], "--frames"),
        (["--frames", "ten"], "--frames"),
        (["--size", "64"], "--size"),
        (["--size", "8x8"], "--size"),
        (["--movers", "-1"], "--movers"),
        (["--fps", "0"], "--fps"),
        (["--seed", "x"], "--seed"),
    ],
)
def test_cli_bad_options_exit_2(tmp_path, capsys, argv, needle):
    from scvo.cli import main

    rc = main(["synth", str(tmp_path / "bad"), *argv])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("scvo: error:") and needle in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "bad").exists()  # nothing written


def test_cli_non_empty_out_exit_2(tmp_path, capsys):
    from scvo.cli import main

    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "f").write_text("")
    assert main(["synth", str(tmp_path / "x"), "--frames", "3", "--size", "32x24", "--quiet"]) == 2
    assert "--overwrite" in capsys.readouterr().err
