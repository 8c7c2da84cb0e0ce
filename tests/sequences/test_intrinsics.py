"""Intrinsics: parsing, the pixel-centre resize rule (same as depth.geometry), crop plans, dataset rules."""

import numpy as np
import pytest
import torch

from depth import geometry
from sequences.errors import SequenceError
from sequences import intrinsics as intr

K_ASYM = np.array([[612.3, 0.0, 301.7], [0.0, 587.9, 251.2], [0.0, 0.0, 1.0]])


def test_scale_intrinsics_is_the_one_in_depth_geometry():
    assert intr.scale_intrinsics is geometry.scale_intrinsics  # one implementation (scvo_base.intrinsics)
    for sx, sy in [(0.5, 0.5), (320 / 640, 256 / 480), (1.7, 0.3)]:
        ours = intr.scale_intrinsics(K_ASYM, sx, sy)
        ref = geometry.scale_intrinsics(torch.tensor(K_ASYM), sx, sy).numpy()
        np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-12)
    batch = np.stack([K_ASYM, 2 * K_ASYM])
    batch[1, 2] = [0, 0, 1]
    np.testing.assert_allclose(intr.scale_intrinsics(batch, 0.5, 0.25)[1], intr.scale_intrinsics(batch[1], 0.5, 0.25))


def test_pixel_centre_rule_matches_cv2_resize():
    # a single bright pixel at (u, v); after cv2.resize (linear, enlarging x2) the intensity-weighted
    # centroid lands where K's rule says: u' = (u + 0.5) * s - 0.5
    import cv2

    img = np.zeros((20, 30), np.float32)
    img[7, 11] = 1.0
    out = cv2.resize(img, (60, 40), interpolation=cv2.INTER_LINEAR)
    v, u = np.mgrid[0:40, 0:60]
    cu, cv = (out * u).sum() / out.sum(), (out * v).sum() / out.sum()
    K = intr.K_from_params(10, 10, 11, 7)  # principal point at the dot
    K2 = intr.scale_intrinsics(K, 2, 2)
    assert abs(K2[0, 2] - cu) < 1e-4 and abs(K2[1, 2] - cv) < 1e-4


@pytest.mark.parametrize(
    "value",
    [[[500, 0, 320], [0, 501, 240], [0, 0, 1]], [500, 501, 320, 240], [500, 0, 320, 0, 501, 240, 0, 0, 1]],
)
def test_as_K_accepts_matrix_and_params(value):
    K = intr.as_K(value, "test")
    np.testing.assert_allclose(K, [[500, 0, 320], [0, 501, 240], [0, 0, 1]])


@pytest.mark.parametrize(
    "value, needle",
    [([1, 2, 3], "3x3 matrix or [fx, fy, cx, cy]"), ([-5, 5, 1, 1], "focal lengths must be positive"),
     ([[1, 0, 0], [0, 1, 0], [0, 1, 1]], "last row"), ("abc", "expected"), ([np.nan, 1, 1, 1], "non-finite")],
)
def test_as_K_rejects_bad_values_with_a_clear_message(value, needle):
    with pytest.raises(SequenceError, match=r"myfile:") as exc:
        intr.as_K(value, "myfile")
    assert needle in str(exc.value)


def test_read_K_file(tmp_path):
    p = tmp_path / "cam.txt"
    p.write_text("# K\n585 0 320\n0 585 240\n0 0 1\n")
    np.testing.assert_allclose(intr.read_K_file(p), intr.K_from_params(585, 585, 320, 240))
    p.write_text("500, 490, 320, 240\n")
    np.testing.assert_allclose(intr.read_K_file(p), intr.K_from_params(500, 490, 320, 240))
    p.write_text("585 0 320\n0 five 240\n0 0 1\n")
    with pytest.raises(SequenceError, match=r"cam.txt:2: not a number: 'five'"):
        intr.read_K_file(p)
    p.write_text("585 0 320\n0 585 240\n")
    with pytest.raises(SequenceError, match="found 6 numbers"):
        intr.read_K_file(p)
    with pytest.raises(SequenceError, match="not found"):
        intr.read_K_file(tmp_path / "nope.txt")


def test_kitti_calib_real_file(shared_data):
    P = intr.read_kitti_calib(shared_data / "kitti07_0-159" / "calib.txt")
    assert set(P) == {"P0", "P1", "P2", "P3"}
    K0, T0 = intr.kitti_camera_from_P(P["P0"])
    np.testing.assert_allclose(K0, intr.K_from_params(707.0912, 707.0912, 601.8873, 183.1104))
    np.testing.assert_allclose(T0, np.eye(4))
    K1, T1 = intr.kitti_camera_from_P(P["P1"])
    # right gray camera: baseline 0.54 m (x_c1 = x_c0 - 0.537 m)
    assert T1[0, 3] == pytest.approx(-379.8145 / 707.0912)
    np.testing.assert_allclose(K1 @ np.hstack([np.eye(3), T1[:3, 3:]]), P["P1"], atol=1e-9)


def test_fov_guess():
    K = intr.fov_K(854, 480, 60.0)
    assert K[0, 0] == K[1, 1] == pytest.approx(427 / np.tan(np.radians(30)))
    assert (K[0, 2], K[1, 2]) == (426.5, 239.5)
    # the image edges are at +-30 deg
    assert np.degrees(np.arctan((853.5 - K[0, 2]) / K[0, 0])) == pytest.approx(30.0, abs=0.1)
    with pytest.raises(SequenceError, match="fov_deg"):
        intr.fov_K(10, 10, 200)


def test_plan_resize_center_crop_keeps_pixels_square():
    plan = intr.plan_resize((640, 480), (320, 256), "center")
    # 640x480 is 4:3, 320x256 is 5:4: keep the full height, crop 600 centred columns
    assert plan.box == (20, 0, 600, 480)
    x0, y0, w, h = plan.box
    sx, sy = plan.scale
    assert abs(sx - sy) < 0.01
    K2 = plan.apply_K(K_ASYM)
    # a 3-D point projects to the same place before and after (through the crop+resize map)
    X = np.array([0.3, -0.2, 2.0])
    p = K_ASYM @ X
    u, v = p[:2] / p[2]
    p2 = K2 @ X
    u2, v2 = p2[:2] / p2[2]
    assert u2 == pytest.approx((u - x0 + 0.5) * sx - 0.5)
    assert v2 == pytest.approx((v - y0 + 0.5) * sy - 0.5)


def test_plan_resize_variants():
    p = intr.plan_resize((1226, 370), (832, 256), "center")
    assert p.box[3] == 370 and p.box[2] == round(370 * 832 / 256) and p.box[0] == (1226 - p.box[2]) // 2
    assert intr.plan_resize((640, 480), (320, 240)).box == (0, 0, 640, 480)
    assert intr.plan_resize((640, 480), (320, 256), "none").box == (0, 0, 640, 480)
    assert intr.plan_resize((640, 480), None).is_identity
    box = intr.plan_resize((640, 480), None, (10, 20, 300, 200))
    assert box.box == (10, 20, 300, 200) and box.out_size == (300, 200)
    with pytest.raises(SequenceError, match="does not fit"):
        intr.plan_resize((640, 480), None, (500, 0, 300, 200))
    with pytest.raises(SequenceError, match="crop"):
        intr.plan_resize((640, 480), (320, 256), "middle")


@pytest.mark.parametrize(
    "folder, name",
    [
        ("rgbd_dataset_freiburg1_xyz", "TUM fr1"),
        ("tum_fr1_xyz_index", "TUM fr1"),
        ("rgbd_dataset_freiburg2_desk", "TUM fr2"),
        ("rgbd_dataset_freiburg3_walking_xyz", "TUM fr3"),
        ("rgbd_bonn_balloon", "BONN RGB-D Dynamic"),
        ("7scenes_redkitchen_0-499", "Microsoft 7-Scenes"),
        ("7-Scenes/redkitchen/seq-01", "Microsoft 7-Scenes"),
        ("bonnie_holiday", None),
        ("fr10_camera", None),
        ("my_office", None),
    ],
)
def test_dataset_rules(tmp_path, folder, name):
    cam = intr.dataset_camera_for_path(tmp_path / folder)
    assert (cam.name if cam else None) == name


def test_dataset_calibration_values():
    fr1 = intr.dataset_camera_for_path("/data/rgbd_dataset_freiburg1_xyz")
    np.testing.assert_allclose(fr1.K, intr.K_from_params(517.3, 516.5, 318.6, 255.3))
    np.testing.assert_allclose(fr1.distortion, [0.2624, -0.9531, -0.0054, 0.0026, 1.1633])
    assert fr1.depth_scale == 5000
    assert intr.TUM_FR3.distortion is None
    bonn = intr.dataset_camera_for_path("/data/rgbd_bonn_crowd")
    np.testing.assert_allclose(bonn.K[[0, 1, 0, 1], [0, 1, 2, 2]], [542.822841, 542.576870, 315.593520, 237.756098])
    seven = intr.SEVEN_SCENES
    assert seven.depth_scale == 1000 and 65535 in seven.depth_invalid
    # conventions.md: RGB pixel = c + 0.91 (p - c) + (-7, -1) for depth pixel p
    p = np.array([100.0, 400.0, 1.0])
    ray = np.linalg.solve(seven.depth_K, p)
    q = seven.K @ ray
    np.testing.assert_allclose(q[:2] / q[2], np.array([320, 240]) + 0.91 * (p[:2] - [320, 240]) + [-7, -1])


def test_distortion_and_transform_validation():
    assert intr.as_distortion([0, 0, 0, 0, 0], "x") is None
    assert intr.as_distortion(None, "x") is None
    with pytest.raises(SequenceError, match="k1 k2 p1 p2"):
        intr.as_distortion([0.1, 0.2, 0.3], "x")
    T = intr.as_transform([[1, 0, 0, 0.1], [0, 1, 0, 0], [0, 0, 1, 0]], "x")
    assert T.shape == (4, 4) and T[0, 3] == 0.1
    with pytest.raises(SequenceError, match="not a rigid transform"):
        intr.as_transform(np.diag([2.0, 1, 1, 1]), "x")


def test_require_stated_intrinsics_is_the_one_rule():
    from types import SimpleNamespace

    from sequences.intrinsics import require_stated_intrinsics

    guessed = SimpleNamespace(path="clip.mp4", sensor=SimpleNamespace(K_source="guess (fov)", fov_deg=60.0))
    stated = SimpleNamespace(path="seq", sensor=SimpleNamespace(K_source="cam.txt", fov_deg=60.0))
    with pytest.raises(ValueError, match=r"clip.mp4: no intrinsics found.*adaptation needs them.*60 deg"):
        require_stated_intrinsics(guessed, False, "adaptation")
    require_stated_intrinsics(guessed, True)
    require_stated_intrinsics(stated, False)
