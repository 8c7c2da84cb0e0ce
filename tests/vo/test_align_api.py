"""The aligner interface the VO loop uses (vo.align): both methods, keyframe handling, masks."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vo.align import AlignerConfig, DirectAligner, Open3DAligner, make_aligner, pose_error

_spec = importlib.util.spec_from_file_location("vo_align_scenes", Path(__file__).with_name("align_scenes.py"))
scenes = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(scenes)

T_KF_CUR = scenes.pose((1.0, -1.5, 0.5), (0.03, -0.02, 0.04))


@pytest.fixture(scope="module")
def pair():
    scene = scenes.Scene()
    return scene.render(np.eye(4)), scene.render(T_KF_CUR)


@pytest.mark.parametrize("method,tol", [("direct", 1e-3), ("open3d", 6e-3)])
def test_make_aligner_tracks_a_known_motion(pair, method, tol):
    kf, cur = pair
    aligner = make_aligner(AlignerConfig(method=method))
    assert isinstance(aligner, DirectAligner if method == "direct" else Open3DAligner)
    assert not aligner.align(cur.image, cur.depth, np.eye(4)).success  # no keyframe yet
    aligner.set_keyframe(kf.image, kf.depth, scenes.K)
    r = aligner.align(cur.image, cur.depth, np.eye(4))
    assert r.success and r.method == method
    assert pose_error(r.T_kf_cur, T_KF_CUR)[0] < tol


@pytest.mark.parametrize("method", ["direct", "open3d"])
def test_masks_pass_through(pair, method):
    kf, cur = pair
    aligner = make_aligner(AlignerConfig(method=method))
    right = np.zeros(kf.depth.shape, bool)
    right[:, scenes.W // 2 :] = True
    aligner.set_keyframe(kf.image, kf.depth, scenes.K, exclude_mask=right)
    full = make_aligner(AlignerConfig(method=method))
    full.set_keyframe(kf.image, kf.depth, scenes.K)
    r_half = aligner.align(cur.image, cur.depth, np.eye(4))
    r_full = full.align(cur.image, cur.depth, np.eye(4))
    assert r_half.success and r_half.num_points < 0.7 * r_full.num_points
    everything = np.ones(kf.depth.shape, bool)
    assert not full.align(cur.image, cur.depth, np.eye(4), exclude_mask=everything).success


def test_config_checks_method():
    with pytest.raises(ValueError, match="method"):
        AlignerConfig(method="icp")


def test_importing_vo_align_does_not_import_open3d_or_numba():
    code = "import sys, vo.align; print('open3d' in sys.modules, 'numba' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=Path(__file__).parents[2])
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False False"
