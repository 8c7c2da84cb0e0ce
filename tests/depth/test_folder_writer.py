"""write_depth_folder on real 7-Scenes frames: layout, values, K, resume, refusal to mix scales."""

import cv2
import numpy as np
import pytest
import torch
import yaml

from depth import DepthNet, DepthPredictor, ModelConfig
from depth.depth_io import read_png16_depth
from depth.folder_writer import write_depth_folder
from depth.geometry import scale_intrinsics

SCENE = "7scenes_redkitchen_0-499"


@pytest.fixture(scope="module")
def predictor():
    torch.manual_seed(0)
    return DepthPredictor(DepthNet(ModelConfig(width=96, height=64)), device="cpu")


@pytest.fixture(scope="module")
def frames(shared_data):
    """Five real 640x480 RGB frames and the sequence's K, read in place with OpenCV."""
    root = shared_data / SCENE
    lines = [l.split() for l in (root / "rgb.txt").read_text().splitlines() if l and not l.startswith("#")]
    K = np.loadtxt(root / "cam.txt")
    images = []
    for _, rel in lines[:5]:
        bgr = cv2.imread(str(root / rel), cv2.IMREAD_COLOR)
        assert bgr is not None, rel
        images.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    ids = [rel.split("/")[-1].rsplit(".", 1)[0] for _, rel in lines[:5]]
    return ids, images, K


def _loader(images, K):
    calls = []

    def load(i):
        calls.append(i)
        return images[i], K

    return load, calls


def test_writes_depth_previews_and_info(tmp_path, predictor, frames):
    ids, images, K = frames
    load, _ = _loader(images, K)
    summary = write_depth_folder(predictor, ids, load, tmp_path, out_size=(320, 240), batch_size=2,
                                 info={"sequence": SCENE}, progress=False)
    assert summary.written == 5 and summary.skipped_existing == 0
    info = yaml.safe_load((tmp_path / "depth_info.yaml").read_text())
    assert info["png_scale"] == 500 and info["size"] == [320, 240] and info["sequence"] == SCENE
    np.testing.assert_allclose(info["K"], scale_intrinsics(K, 0.5, 0.5), atol=1e-6)
    expected, _ = predictor.predict_depth(images, K, out_size=(320, 240))
    for i, fid in enumerate(ids):
        png = cv2.imread(str(tmp_path / "depth" / f"{fid}.png"), cv2.IMREAD_UNCHANGED)
        assert png.dtype == np.uint16 and png.shape == (240, 320)
        np.testing.assert_allclose(read_png16_depth(tmp_path / "depth" / f"{fid}.png", 500), expected[i], atol=1.01 / 1000)
        preview = cv2.imread(str(tmp_path / "preview" / f"{fid}.jpg"))
        assert preview.shape == (240, 320, 3)


def test_resume_skips_finished_frames_without_loading_them(tmp_path, predictor, frames):
    ids, images, K = frames
    load, calls = _loader(images, K)
    write_depth_folder(predictor, ids[:3], load, tmp_path, progress=False)
    calls.clear()
    (tmp_path / "preview" / f"{ids[1]}.jpg").unlink()  # an interrupted frame
    summary = write_depth_folder(predictor, ids, load, tmp_path, progress=False)
    assert summary.written == 3 and summary.skipped_existing == 2
    assert calls == [1, 3, 4]
    assert len(list((tmp_path / "depth").iterdir())) == 5
    # default size is the input's
    assert cv2.imread(str(tmp_path / "depth" / f"{ids[4]}.png"), cv2.IMREAD_UNCHANGED).shape == (480, 640)


def test_resume_with_another_scale_is_refused(tmp_path, predictor, frames):
    ids, images, K = frames
    load, _ = _loader(images, K)
    write_depth_folder(predictor, ids[:1], load, tmp_path, progress=False, out_size="model")
    with pytest.raises(ValueError, match="png_scale=500"):
        write_depth_folder(predictor, ids, load, tmp_path, png_scale=100, out_size="model", progress=False)
    with pytest.raises(ValueError, match="size='model'"):
        write_depth_folder(predictor, ids, load, tmp_path, progress=False)
    summary = write_depth_folder(predictor, ids[:1], load, tmp_path, png_scale=100, overwrite=True, progress=False)
    assert summary.written == 1


def test_bad_arguments(tmp_path, predictor, frames):
    ids, images, K = frames
    load, _ = _loader(images, K)
    with pytest.raises(ValueError, match="saturates"):
        write_depth_folder(predictor, ids, load, tmp_path, png_scale=1000, progress=False)
    with pytest.raises(ValueError, match="unique"):
        write_depth_folder(predictor, [ids[0], ids[0]], load, tmp_path, progress=False)
    with pytest.raises(ValueError, match="plain file names"):
        write_depth_folder(predictor, ["../x"], load, tmp_path, progress=False)
