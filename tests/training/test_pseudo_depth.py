"""Pseudo-depth teachers and their cache: folder maps at any resolution and in every documented
format, disparity conversion, TorchScript and ONNX teachers built here, resumable caching, and the
errors a user sees (missing pseudo-depth, bad specs, changed settings)."""

import json
import os
import sys
import warnings

import cv2
import numpy as np
import pytest
import torch

from training.pseudo_depth import (
    FolderTeacher,
    OnnxTeacher,
    PseudoDepthCache,
    PseudoDepthConfig,
    PseudoDepthMissing,
    TorchScriptTeacher,
    cache_for,
    command_hint,
    compute_pseudo_depth,
    make_teacher,
    parse_teacher_spec,
    read_depth_map,
    teacher_name,
    to_depth_like,
)
from training.pseudo_depth.config import IMAGENET_MEAN, IMAGENET_STD

STORE = (160, 120)  # stored maps at a quarter of 640x480, to keep the tests small


@pytest.fixture(scope="module")
def kitchen(shared_data):
    from sequences import open_sequence

    return open_sequence(shared_data / "7scenes_redkitchen_0-499", end=5, load_depth=False)


class CountingTeacher:
    """Wraps a teacher and counts predictions (to see what a rerun recomputes)."""

    def __init__(self, inner):
        self.inner, self.calls = inner, []
        self.name, self.kind, self.needs_image = inner.name, inner.kind, inner.needs_image

    def settings(self):
        return self.inner.settings()

    def for_sequence(self, seq):
        self.inner = self.inner.for_sequence(seq)
        return self

    def predict(self, image, frame_id):
        self.calls.append(frame_id)
        return self.inner.predict(image, frame_id)


def _ramp(h, w, seed):
    """A positive depth-like map with structure (a slanted plane plus a box)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    d = 2.0 + u / w + 0.5 * v / h + 0.1 * seed
    d[h // 4: h // 2, w // 3: w // 2] *= 0.5
    return d


def _write_maps(folder, frame_ids, ext, size=(64, 48), disparity=False):
    folder.mkdir(parents=True, exist_ok=True)
    maps = {}
    for i, fid in enumerate(frame_ids):
        d = _ramp(size[1], size[0], i)
        x = 1.0 / d if disparity else d
        maps[fid] = d
        if ext == ".npy":
            np.save(folder / f"{fid}.npy", x[None])  # (1, H, W) is accepted
        elif ext == ".png":
            cv2.imwrite(str(folder / f"{fid}.png"), np.round(x / x.max() * 60000).astype(np.uint16))
        else:
            cv2.imwrite(str(folder / f"{fid}{ext}"), x)
    return maps


# --- conversion -------------------------------------------------------------------------------------


def test_depth_like_conversion():
    z = _ramp(30, 40, 0)
    out = to_depth_like(z * 7.0, "depth")
    assert out.dtype == np.float32 and np.median(out) == pytest.approx(1.0)
    np.testing.assert_allclose(out, z / np.median(z), rtol=1e-6)  # scale removed, shape kept
    disp = 3.0 / z
    np.testing.assert_allclose(to_depth_like(disp, "disparity"), z / np.median(z), rtol=1e-5)
    sky = disp.copy()
    sky[:2] = -0.01  # DPT-style "infinitely far" rows
    far = to_depth_like(sky, "disparity")
    assert np.all(far[:2] > 10 * np.median(far)) and np.isfinite(far).all()
    with pytest.raises(ValueError, match=r"map\.npy: 3 of 1200 depth values are <= 0"):
        bad = z.copy()
        bad[0, :3] = 0
        to_depth_like(bad, "depth", where="map.npy")
    with pytest.raises(ValueError, match="not finite"):
        to_depth_like(np.full((4, 4), np.nan), "depth")
    with pytest.raises(ValueError, match="single-channel"):
        to_depth_like(np.ones((4, 4, 3)), "depth")
    with pytest.raises(ValueError, match="kind"):
        to_depth_like(z, "inverse")


@pytest.mark.parametrize("ext", [".npy", ".png", ".pfm", ".tiff"])
def test_read_depth_map_formats(tmp_path, ext):
    maps = _write_maps(tmp_path, ["f"], ext)
    x = read_depth_map(tmp_path / f"f{ext}")
    assert x.shape == (48, 64) and x.dtype == np.float32
    ratio = x / maps["f"]
    np.testing.assert_allclose(ratio / ratio.mean(), 1.0, atol=1e-3)  # equal up to scale
    (tmp_path / "bad.npy").write_bytes(b"not numpy")
    with pytest.raises(ValueError, match=r"bad\.npy"):
        read_depth_map(tmp_path / "bad.npy")
    with pytest.raises(ValueError, match="unsupported"):
        read_depth_map(tmp_path / "f.jpg")


# --- folder teacher + cache ------------------------------------------------------------------------


@pytest.mark.parametrize("ext,kind", [(".npy", "depth"), (".png", "disparity"), (".pfm", "depth")])
def test_folder_teacher_resizes_and_converts(tmp_path, kitchen, ext, kind):
    ids = [kitchen.frame_id(i) for i in range(len(kitchen))]
    maps = _write_maps(tmp_path / "maps", ids, ext, disparity=kind == "disparity")
    teacher = FolderTeacher(tmp_path / "maps", kind=kind)
    cache = PseudoDepthCache(tmp_path / "cache", teacher.name)
    run = compute_pseudo_depth(kitchen, teacher, cache, storage_size=STORE, progress=False)
    assert (run.computed, run.skipped) == (5, 0)
    for fid in ids:
        got = cache.load(fid)
        assert got.shape == (STORE[1], STORE[0]) and got.dtype == np.float32
        ref = cv2.resize(maps[fid], STORE, interpolation=cv2.INTER_LINEAR)  # 64x48 -> 160x120 enlarges
        ref = ref / np.median(ref)
        # equal up to the teacher's scale (and 16-bit quantisation of the disparity PNG)
        np.testing.assert_allclose(got / np.median(got), ref / np.median(ref), rtol=0.02 if kind == "disparity" else 3e-3)
    m = cache.read_manifest()
    assert m["teacher"] == "folder-maps" and m["settings"]["kind"] == kind
    assert m["image_size"] == [640, 480] and m["storage_size"] == list(STORE)
    size, K = cache.storage_geometry()
    assert size == STORE and K[0, 0] == pytest.approx(kitchen.K[0, 0] / 4)


def test_cache_is_resumable(tmp_path, kitchen):
    ids = [kitchen.frame_id(i) for i in range(len(kitchen))]
    _write_maps(tmp_path / "maps", ids, ".npy")
    teacher = CountingTeacher(FolderTeacher(tmp_path / "maps"))
    cache = PseudoDepthCache(tmp_path / "cache", teacher.name)
    assert compute_pseudo_depth(kitchen, teacher, cache, storage_size=STORE, progress=False).computed == 5
    assert teacher.calls == ids
    mtimes = {f: cache.path(f).stat().st_mtime_ns for f in ids}
    teacher.calls.clear()
    second = compute_pseudo_depth(kitchen, teacher, cache, storage_size=STORE, progress=False)
    assert (second.computed, second.skipped) == (0, 5) and teacher.calls == []
    cache.path(ids[2]).unlink()  # an interrupted or damaged run
    third = compute_pseudo_depth(kitchen, teacher, cache, storage_size=STORE, progress=False)
    assert (third.computed, third.skipped) == (1, 4) and teacher.calls == [ids[2]]
    for f in ids:
        if f != ids[2]:
            assert cache.path(f).stat().st_mtime_ns == mtimes[f]
    assert not [p for p in os.listdir(cache.directory) if p.endswith(".tmp")]  # atomic writes leave nothing


def test_changed_settings_need_overwrite(tmp_path, kitchen):
    ids = [kitchen.frame_id(i) for i in range(len(kitchen))]
    _write_maps(tmp_path / "maps", ids, ".npy")
    cache = PseudoDepthCache(tmp_path / "cache", "t")
    compute_pseudo_depth(kitchen, FolderTeacher(tmp_path / "maps", name="t"), cache, storage_size=STORE, progress=False)
    disparity = FolderTeacher(tmp_path / "maps", kind="disparity", name="t")
    with pytest.raises(ValueError, match="different settings.*overwrite"):
        compute_pseudo_depth(kitchen, disparity, cache, storage_size=STORE, progress=False)
    with pytest.raises(ValueError, match="storage_size"):
        compute_pseudo_depth(kitchen, FolderTeacher(tmp_path / "maps", name="t"), cache, storage_size=(80, 60), progress=False)
    run = compute_pseudo_depth(kitchen, disparity, cache, storage_size=STORE, overwrite=True, progress=False)
    assert run.computed == 5 and cache.read_manifest()["settings"]["kind"] == "disparity"


def test_missing_maps_in_folder_are_reported(tmp_path, kitchen):
    ids = [kitchen.frame_id(i) for i in range(len(kitchen))]
    _write_maps(tmp_path / "maps", ids[:2], ".npy")
    cache = PseudoDepthCache(tmp_path / "cache", "t")
    with pytest.raises(ValueError, match=rf"3 of 5 frames have no map in .*maps.*first missing: {ids[2]}, {ids[3]}, {ids[4]}"):
        compute_pseudo_depth(kitchen, FolderTeacher(tmp_path / "maps"), cache, progress=False)
    assert cache.missing(ids) == ids  # nothing half-done was written


def test_missing_pseudo_depth_error_text(tmp_path):
    cache = PseudoDepthCache(tmp_path / "c", "onnx-dpt")
    ids = [f"{i:06d}" for i in range(10)]
    for f in ids[:3]:
        cache.save(f, np.ones((4, 5), np.float32))
    assert cache.missing(ids) == ids[3:]
    cfg = PseudoDepthConfig(teacher="onnx:dpt.onnx", kind="disparity", cache_dir=str(tmp_path))
    hint = command_hint("/data/seq", cfg)
    assert hint == f"scvo pseudo-depth /data/seq --teacher onnx:dpt.onnx --kind disparity --cache-dir {tmp_path}"
    with pytest.raises(PseudoDepthMissing) as err:
        cache.require(ids, hint=hint)
    msg = str(err.value)
    assert "7 of 10 frames have no pseudo-depth for teacher onnx-dpt" in msg
    assert "first missing: 000003, 000004, 000005, 000006, 000007, ..." in msg
    assert f"run `{hint}`" in msg
    assert isinstance(err.value, ValueError)  # the CLI turns it into one line, exit 2
    cache.require(ids[:3])
    with pytest.raises(PseudoDepthMissing, match="000009"):
        cache.load("000009")
    with pytest.raises(ValueError, match="file name"):
        cache.path("a/b")


def test_cache_locations(tmp_path, monkeypatch):
    seq = tmp_path / "seq"
    seq.mkdir()
    cfg = PseudoDepthConfig(teacher="synthetic")
    # default: the user's cache folder, never the input folder
    monkeypatch.setenv("SCVO_CACHE_DIR", str(tmp_path / "user"))
    default = cache_for(seq, "seq", cfg).directory
    assert default.parent.parent == tmp_path / "user" / "pseudo_depth" and default.name == "synthetic"
    monkeypatch.delenv("SCVO_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_for(seq, "seq", cfg).directory.parent.parent == tmp_path / "xdg" / "scvo" / "pseudo_depth"
    # a cache an earlier version made beside the sequence is still found (read, never created)
    legacy = seq / "pseudo_depth_cache" / "synthetic"
    legacy.mkdir(parents=True)
    (legacy / "manifest.json").write_text("{}")
    assert cache_for(seq, "seq", cfg).directory == legacy
    video = tmp_path / "clip.mp4"
    video.write_bytes(b"")
    (tmp_path / "clip.mp4.pseudo_depth_cache" / "synthetic").mkdir(parents=True)
    (tmp_path / "clip.mp4.pseudo_depth_cache" / "synthetic" / "manifest.json").write_text("{}")
    assert cache_for(video, "clip", cfg).directory == tmp_path / "clip.mp4.pseudo_depth_cache" / "synthetic"
    other = cache_for(seq, "seq", PseudoDepthConfig(teacher="folder:{seq}/leres", cache_dir=str(tmp_path / "c")))
    assert other.directory.parent.parent == tmp_path / "c" and other.directory.name == "folder-leres"
    assert other.directory.parent.name.startswith("seq-")


def test_teacher_specs():
    assert parse_teacher_spec("synthetic") == ("synthetic", "")
    assert parse_teacher_spec("onnx:/m/dpt.onnx") == ("onnx", "/m/dpt.onnx")
    assert parse_teacher_spec("folder:C:/maps") == ("folder", "C:/maps")
    assert teacher_name(PseudoDepthConfig(teacher="torchscript:/m/leres50.pt")) == "torchscript-leres50"
    assert teacher_name(PseudoDepthConfig(teacher="folder:{seq}/dpt", name="mine")) == "mine"
    for bad, match in (("midas", "unknown teacher"), ("onnx", "needs a path"), ("synthetic:x", "no argument"), ("", "unknown")):
        with pytest.raises(ValueError, match=match):
            parse_teacher_spec(bad)
    with pytest.raises(ValueError, match="not found"):
        make_teacher(PseudoDepthConfig(teacher="onnx:/nonexistent/model.onnx"))


# --- model teachers -----------------------------------------------------------------------------------


class TinyDepthModel(torch.nn.Module):
    """A 'teacher' whose output is a known function of its normalised input."""

    def forward(self, x):
        return 2.0 + torch.tanh(x.mean(1, keepdim=True))


def _reference(image, input_size):
    """What the teacher pipeline must produce, computed independently in numpy."""
    x = cv2.resize(image, input_size, interpolation=cv2.INTER_AREA) if input_size else image
    x = (x.astype(np.float32) / 255 - np.float32(IMAGENET_MEAN)) / np.float32(IMAGENET_STD)
    y = 2.0 + np.tanh(x.mean(-1))
    y = y / np.median(y)
    return cv2.resize(y, STORE, interpolation=cv2.INTER_AREA if y.shape[1] > STORE[0] else cv2.INTER_LINEAR)


@pytest.fixture(scope="module")
def torchscript_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("ts") / "tiny.pt"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.jit.trace(TinyDepthModel(), torch.rand(1, 3, 48, 64)).save(str(path))
    return path


def test_torchscript_teacher(tmp_path, kitchen, torchscript_file):
    teacher = TorchScriptTeacher(torchscript_file, input_size=(224, 160))
    assert teacher.name == "torchscript-tiny" and teacher.settings()["sha256"]
    cache = PseudoDepthCache(tmp_path / "cache", teacher.name)
    compute_pseudo_depth(kitchen, teacher, cache, storage_size=STORE, progress=False)
    for i in range(len(kitchen)):
        got = cache.load(kitchen.frame_id(i))
        np.testing.assert_allclose(got, _reference(kitchen[i].image, (224, 160)), rtol=2e-3)
    # without input_size the model sees the image at its own size
    native = TorchScriptTeacher(torchscript_file).predict(kitchen[0].image, "x")
    assert native.shape == (480, 640)


@pytest.fixture(scope="module")
def onnx_file(tmp_path_factory):
    pytest.importorskip("onnxruntime")
    path = tmp_path_factory.mktemp("onnx") / "tiny.onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(TinyDepthModel(), (torch.rand(1, 3, 96, 128),), str(path), input_names=["image"],
                          output_names=["depth"], dynamo=False)
    return path


def test_onnx_teacher_uses_model_input_size(tmp_path, kitchen, onnx_file):
    teacher = OnnxTeacher(onnx_file)
    assert teacher.input_size == (128, 96)  # read from the model's fixed input shape
    cache = PseudoDepthCache(tmp_path / "cache", teacher.name)
    run = compute_pseudo_depth(kitchen, teacher, cache, storage_size=STORE, progress=False)
    assert run.computed == 5
    for i in range(len(kitchen)):
        np.testing.assert_allclose(cache.load(kitchen.frame_id(i)), _reference(kitchen[i].image, (128, 96)), rtol=2e-3)
    assert json.loads((cache.directory / "manifest.json").read_text())["settings"]["input_size"] == [128, 96]


def test_onnx_teacher_without_onnxruntime(monkeypatch, onnx_file):
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import fails as if not installed
    with pytest.raises(ValueError, match="needs onnxruntime"):
        OnnxTeacher(onnx_file)


def test_model_files_that_are_not_models(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00" * 64)
    with pytest.raises(ValueError, match="junk.pt: cannot load"):
        TorchScriptTeacher(junk)
    pytest.importorskip("onnxruntime")
    junk_onnx = tmp_path / "junk.onnx"
    junk_onnx.write_bytes(b"\x00" * 64)
    with pytest.raises(ValueError, match="junk.onnx: cannot load"):
        OnnxTeacher(junk_onnx)
