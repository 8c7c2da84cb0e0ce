"""Decode once: every frame of a sequence resized to the cache size and stored in memory-mapped
``.npy`` files, so training epochs read pixels without decoding a JPEG/PNG again.

One cache folder per (sequence as opened, cache size, resize mode)::

    <root>/<name>-<key>/meta.json     frame ids, timestamps, cache size, K at cache size, source K/size
    <root>/<name>-<key>/images.npy    (N, Hc, Wc, 3) uint8 RGB
    <root>/<name>-<key>/depth.npy     (N, Hc, Wc) float16 metres, 0 = invalid (if the sequence has depth)
    <root>/<name>-<key>/masks.npy     (N, Hc, Wc) uint8, 1 = moving object (if the sequence has masks)
    <root>/<name>-<key>/gt_poses.npy  (N, 4, 4) float64 ground-truth T_world_cam, NaN where there is none
    <root>/<name>-<key>/motion-*.npy  static-filter measures, computed on first use
    <root>/<name>-<key>/pseudo-*.npy  (N, Hc, Wc) float16 pseudo-depth mapped into the cache frame

``key`` hashes the sequence description (path, format, K, depth scale, options ...), its frame ids,
the image files' sizes and times, the cache size and mode. The build writes into ``<name>-<key>.partial``
(resumable: a ``done.npy`` mask records finished frames) and renames it when complete; a lock file
makes concurrent builders (DDP ranks, two runs) wait for one another instead of racing.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from scvo_base.intrinsics import scale_intrinsics

CACHE_VERSION = 1
_FLUSH_EVERY = 32


def default_cache_root() -> Path:
    env = os.environ.get("SCVO_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "scvo" / "frames"


def _safe(name: str) -> str:
    out = "".join(c if c.isalnum() or c in "._-" else "_" for c in name).strip("._")
    return out[:60] or "sequence"


@contextlib.contextmanager
def _locked(path: Path):
    """An exclusive advisory lock on ``path`` (waits for another holder)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        try:
            import fcntl

            fcntl.flock(f, fcntl.LOCK_EX)
        except ImportError:  # no fcntl (Windows): no cross-process lock
            pass
        yield


def _atomic_json(path: Path, data: dict) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def _atomic_npy(path: Path, arr: np.ndarray) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as f:
        np.save(f, arr)
    os.replace(tmp, path)


def crop_box(src_size: tuple[int, int], out_size: tuple[int, int], resize: str) -> tuple[int, int, int, int]:
    """(x0, y0, w, h) of the source region that is resized to ``out_size``: the whole image for
    "stretch", the largest centred region with the output's aspect ratio for "crop"."""
    w, h = src_size
    if resize == "stretch":
        return 0, 0, w, h
    if resize != "crop":
        raise ValueError(f"resize mode must be 'stretch' or 'crop', got {resize!r}")
    target = out_size[0] / out_size[1]
    if w / h > target:
        cw = int(round(h * target))
        return (w - cw) // 2, 0, cw, h
    ch = int(round(w / target))
    return 0, (h - ch) // 2, w, ch


def resize_intrinsics(K: np.ndarray, box: tuple[int, int, int, int], out_size: tuple[int, int]) -> np.ndarray:
    """K after cropping ``box`` then resizing it to ``out_size`` (pixel-centre rule)."""
    x0, y0, w, h = box
    K = np.asarray(K, dtype=np.float64).copy()
    K[0, 2] -= x0
    K[1, 2] -= y0
    return scale_intrinsics(K, out_size[0] / w, out_size[1] / h)


def resize_region(x: np.ndarray, box: tuple[int, int, int, int], out_size: tuple[int, int], nearest: bool) -> np.ndarray:
    x0, y0, w, h = box
    x = x[y0:y0 + h, x0:x0 + w]
    if (w, h) == tuple(out_size):
        return np.ascontiguousarray(x)
    if nearest:
        interp = cv2.INTER_NEAREST
    else:
        interp = cv2.INTER_AREA if out_size[0] * out_size[1] < w * h else cv2.INTER_LINEAR
    return cv2.resize(np.ascontiguousarray(x), tuple(out_size), interpolation=interp)


def map_between(x: np.ndarray, K_src: np.ndarray, K_dst: np.ndarray, dst_size: tuple[int, int]) -> np.ndarray:
    """Resample a map aligned with intrinsics K_src into the view with K_dst (same camera, cropped
    and/or resized: an axis-aligned affine map read off the two K). Area-averaged when the map is a
    plain crop + shrink, bilinear otherwise."""
    K_src = np.asarray(K_src, float)
    K_dst = np.asarray(K_dst, float)
    ax, ay = K_dst[0, 0] / K_src[0, 0], K_dst[1, 1] / K_src[1, 1]
    bx, by = K_dst[0, 2] - ax * K_src[0, 2], K_dst[1, 2] - ay * K_src[1, 2]
    if abs(K_src[0, 1]) > 1e-9 or abs(K_dst[0, 1]) > 1e-9:
        raise ValueError("cannot map pseudo-depth between cameras with skewed intrinsics")
    # a crop [x0, x0 + w) resized to W: u' = (u - x0 + 0.5) W / w - 0.5
    w, h = dst_size[0] / ax, dst_size[1] / ay
    x0, y0 = ((ax - 1) / 2 - bx) / ax, ((ay - 1) / 2 - by) / ay
    box = [x0, y0, w, h]
    if all(abs(v - round(v)) < 1e-3 for v in box):
        x0, y0, w, h = (int(round(v)) for v in box)
        if x0 >= 0 and y0 >= 0 and x0 + w <= x.shape[1] and y0 + h <= x.shape[0]:
            return resize_region(x, (x0, y0, w, h), dst_size, nearest=False)
    A = np.array([[ax, 0.0, bx], [0.0, ay, by]])
    return cv2.warpAffine(np.ascontiguousarray(x), A, tuple(dst_size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _stat_key(seq) -> list:
    """Sizes and modification times of the first and last image file (catches replaced files)."""
    out = []
    for i in {0, len(seq) - 1}:
        try:
            p = str(seq.image_path(i)).split("#")[0]
            st = os.stat(p)
            out.append([p, st.st_size, st.st_mtime_ns])
        except (OSError, AttributeError, IndexError):
            out.append(None)
    return out


def _describe(seq) -> dict:
    if hasattr(seq, "describe"):
        d = dict(seq.describe())
        d.pop("skipped", None)  # grows as unreadable frames are met; not a property of the frames cached
        return d
    return {"path": str(seq.path), "frames": len(seq), "K": np.asarray(seq.K).tolist(), "size": list(seq.size)}


def cache_key(seq, size: tuple[int, int], resize: str) -> str:
    frame_ids = [seq.frame_id(i) for i in range(len(seq))]
    blob = json.dumps(
        {
            "version": CACHE_VERSION,
            "path": str(Path(seq.path).resolve()),
            "describe": _describe(seq),
            "frame_ids": hashlib.sha1("\n".join(frame_ids).encode()).hexdigest(),
            "files": _stat_key(seq),
            "size": list(size),
            "resize": resize,
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha1(blob.encode()).hexdigest()[:16]


class CachedSequence:
    """A built cache: metadata in memory, arrays memory-mapped on first use in each process."""

    def __init__(self, directory: str | os.PathLike):
        self.directory = Path(directory)
        try:
            self.meta = json.loads((self.directory / "meta.json").read_text())
        except FileNotFoundError:
            raise ValueError(f"{self.directory}: not a frame cache (no meta.json)") from None
        self._arrays: dict[str, np.ndarray] = {}

    def __getstate__(self):  # workers re-open the memory maps instead of receiving copies
        return {"directory": self.directory, "meta": self.meta, "_arrays": {}}

    def __len__(self) -> int:
        return int(self.meta["frames"])

    @property
    def name(self) -> str:
        return self.meta["name"]

    @property
    def path(self) -> str:
        return self.meta["path"]

    @property
    def size(self) -> tuple[int, int]:
        return tuple(self.meta["size"])

    @property
    def K(self) -> np.ndarray:
        return np.asarray(self.meta["K"], dtype=np.float64)

    @property
    def frame_ids(self) -> list[str]:
        return self.meta["frame_ids"]

    @property
    def has_depth(self) -> bool:
        return bool(self.meta["has_depth"])

    @property
    def has_masks(self) -> bool:
        return bool(self.meta["has_masks"])

    def _array(self, name: str) -> np.ndarray:
        arr = self._arrays.get(name)
        if arr is None:
            arr = np.load(self.directory / name, mmap_mode="r")
            self._arrays[name] = arr
        return arr

    def images(self) -> np.ndarray:
        return self._array("images.npy")

    def depth(self) -> np.ndarray | None:
        return self._array("depth.npy") if self.has_depth else None

    def masks(self) -> np.ndarray | None:
        return self._array("masks.npy") if self.has_masks else None

    @property
    def has_poses(self) -> bool:
        return bool(self.meta.get("has_poses", False))

    def gt_poses(self) -> np.ndarray:
        """(N, 4, 4) ground-truth T_world_cam of the cached frames; NaN rows where there is none."""
        return self._array("gt_poses.npy")

    def array(self, name: str) -> np.ndarray:
        """Any other array of this cache (e.g. a ``pseudo-*.npy`` from ``pseudo_depth_array``)."""
        return self._array(name)

    # --- derived data, computed once and stored beside the frames ---------------------------------

    def motion(self, frame_skip: int, measure: str, analysis_width: int, train_size: tuple[int, int],
               progress: bool = True) -> np.ndarray:
        """``motion.sequence_motion`` of the cached frames, cached in this folder."""
        from training.data.motion import sequence_motion

        p = self.directory / f"motion-{measure}-k{frame_skip}-w{analysis_width}-{train_size[0]}x{train_size[1]}.npy"
        if not p.is_file():
            with _locked(self.directory / ".derived.lock"):  # DDP ranks: one computes, the others wait
                if not p.is_file():
                    m = sequence_motion(self.images(), frame_skip, measure, analysis_width, train_size,
                                        progress=progress, desc=f"motion {self.name}")
                    _atomic_npy(p, m)
        return np.load(p)

    def pseudo_depth_array(self, pcache, progress: bool = True) -> str:
        """Map every frame's cached pseudo-depth into this cache's frame (once); returns the array's
        name for ``array()``. All frames must have pseudo-depth (else PseudoDepthMissing). The name
        hashes the pseudo-depth cache's manifest and files, so a recomputed cache is mapped again."""
        pcache.require(self.frame_ids)
        manifest = pcache.read_manifest()
        entries = sorted((e.name, e.stat().st_mtime_ns, e.stat().st_size) for e in os.scandir(pcache.directory) if e.name.endswith(".npy"))
        key = hashlib.sha1(json.dumps([str(pcache.directory.resolve()), manifest, entries], sort_keys=True).encode()).hexdigest()[:12]
        name = f"pseudo-{_safe(pcache.teacher_name)}-{key}.npy"
        p = self.directory / name
        if not p.is_file():
            with _locked(self.directory / ".derived.lock"):
                if not p.is_file():
                    self._map_pseudo_depth(pcache, p, progress)
        return name

    def _map_pseudo_depth(self, pcache, p: Path, progress: bool) -> None:
        from tqdm import tqdm

        (sw, sh), K_store = pcache.storage_geometry()
        name = p.name
        w, h = self.size
        if K_store[0, 0] < 0.99 * self.K[0, 0] or K_store[1, 1] < 0.99 * self.K[1, 1]:
            warnings.warn(
                f"{pcache.directory}: pseudo-depth stored at {sw}x{sh} is coarser than the training frames need "
                f"(cache {w}x{h}); it is upsampled. Recompute with a larger --storage-size for sharp edges.",
                stacklevel=3,
            )
        tmp = self.directory / f".{name}.{os.getpid()}.partial"
        out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float16, shape=(len(self), h, w))
        for i, fid in enumerate(tqdm(self.frame_ids, desc=f"pseudo-depth into cache {self.name}", unit="frame", disable=not progress)):
            src = pcache.load(fid)
            if src.shape != (sh, sw):
                raise ValueError(f"{pcache.path(fid)}: shape {src.shape} differs from the manifest's storage size {sw}x{sh}")
            out[i] = map_between(src, K_store, self.K, (w, h))
        out.flush()
        del out
        os.replace(tmp, p)


def _frame_to_cache(seq, i: int, box, size, has_depth: bool, has_masks: bool):
    frame = seq[i]
    img = frame.image
    if img.dtype != np.uint8:  # a sequence opened with float images
        img = np.clip(np.rint(np.asarray(img, np.float32) * 255.0), 0, 255).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    src_size = (img.shape[1], img.shape[0])
    if src_size != tuple(seq.size):
        raise ValueError(f"{frame.path or seq.path}: frame {i} is {src_size[0]}x{src_size[1]}, the sequence says {seq.size[0]}x{seq.size[1]}")
    out_img = resize_region(img, box, size, nearest=False)
    out_depth = out_mask = None
    if has_depth:
        d = frame.depth if frame.depth is not None else np.zeros(img.shape[:2], np.float32)
        out_depth = resize_region(np.asarray(d, np.float32), box, size, nearest=True).astype(np.float16)
    if has_masks:
        m = frame.mask if frame.mask is not None else np.zeros(img.shape[:2], bool)
        out_mask = resize_region(np.asarray(m, np.uint8), box, size, nearest=True)
    return out_img, out_depth, out_mask


def build_frame_cache(seq, root: str | os.PathLike, size: tuple[int, int], resize: str = "stretch", *,
                      threads: int = 2, progress: bool = True) -> CachedSequence:
    """Decode and resize every frame of ``seq`` into a cache under ``root`` (or reuse the one there)."""
    from tqdm import tqdm

    size = (int(size[0]), int(size[1]))
    root = Path(root)
    n = len(seq)
    if n == 0:
        raise ValueError(f"{seq.path}: sequence has no frames")
    key = cache_key(seq, size, resize)
    final = root / f"{_safe(seq.name)}-{key}"
    if (final / "meta.json").is_file():
        return CachedSequence(final)
    partial = final.with_name(final.name + ".partial")
    with _locked(final.with_name(final.name + ".lock")):
        if (final / "meta.json").is_file():  # another process built it while we waited
            return CachedSequence(final)
        src_size = tuple(int(v) for v in seq.size)
        box = crop_box(src_size, size, resize)
        has_depth = bool(seq.has_depth) if hasattr(seq, "has_depth") else seq[0].depth is not None
        depth_K = getattr(seq, "depth_K", None)
        if has_depth and depth_K is not None and not np.allclose(depth_K, seq.K):
            # raw depth in its own camera (register_depth=False): not pixel-aligned with the image
            warnings.warn(f"{seq.path}: depth is not registered to the RGB image; samples carry no depth_gt",
                          stacklevel=2)
            has_depth = False
        has_masks = bool(seq.has_masks) if hasattr(seq, "has_masks") else seq[0].mask is not None
        meta = {
            "version": CACHE_VERSION,
            "name": seq.name,
            "path": str(seq.path),
            "frames": n,
            "frame_ids": [seq.frame_id(i) for i in range(n)],
            "timestamps": [float(t) for t in np.asarray(seq.timestamps, np.float64)],
            "size": list(size),
            "resize": resize,
            "crop_box": list(box),
            "K": resize_intrinsics(seq.K, box, size).tolist(),
            "source_size": list(src_size),
            "source_K": np.asarray(seq.K, np.float64).tolist(),
            "has_depth": has_depth,
            "has_masks": has_masks,
            "sequence": _describe(seq),
        }
        gt = np.asarray(seq.gt_poses, np.float64) if hasattr(seq, "gt_poses") else np.full((n, 4, 4), np.nan)
        if gt.shape != (n, 4, 4):
            raise ValueError(f"{seq.path}: gt_poses has shape {gt.shape}, expected ({n}, 4, 4)")
        meta["has_poses"] = bool(np.isfinite(gt[:, 0, 0]).any())
        w, h = size
        arrays = {"images.npy": (np.uint8, (n, h, w, 3))}
        if has_depth:
            arrays["depth.npy"] = (np.float16, (n, h, w))
        if has_masks:
            arrays["masks.npy"] = (np.uint8, (n, h, w))
        resumable = partial.is_dir() and (partial / "meta.json").is_file() and (partial / "done.npy").is_file()
        if resumable:
            old = json.loads((partial / "meta.json").read_text())
            resumable = json.dumps(old, sort_keys=True, default=str) == json.dumps(meta, sort_keys=True, default=str)
        if resumable:
            done = np.load(partial / "done.npy")
            maps = {k: np.load(partial / k, mmap_mode="r+") for k in arrays}
        else:
            shutil.rmtree(partial, ignore_errors=True)
            partial.mkdir(parents=True)
            _atomic_json(partial / "meta.json", json.loads(json.dumps(meta, default=str)))
            done = np.zeros(n, bool)
            maps = {k: np.lib.format.open_memmap(partial / k, mode="w+", dtype=dt, shape=sh) for k, (dt, sh) in arrays.items()}

        def checkpoint():
            for m in maps.values():
                m.flush()
            _atomic_npy(partial / "done.npy", done)

        todo = np.flatnonzero(~done)
        # decoding releases the GIL, so threads overlap; a video must be read in order by one reader
        pool_size = 1 if getattr(seq, "format", "") == "video" else max(1, int(threads))
        try:
            with ThreadPoolExecutor(pool_size) as pool:
                results = pool.map(lambda i: _frame_to_cache(seq, int(i), box, size, has_depth, has_masks), todo)
                for count, (i, (img, d, m)) in enumerate(
                    tqdm(zip(todo, results), total=len(todo), desc=f"caching {seq.name} at {w}x{h}", unit="frame",
                         disable=not progress or not len(todo)), start=1
                ):
                    maps["images.npy"][i] = img
                    if has_depth:
                        maps["depth.npy"][i] = d
                    if has_masks:
                        maps["masks.npy"][i] = m
                    done[i] = True
                    if count % _FLUSH_EVERY == 0:
                        checkpoint()
        finally:
            checkpoint()
            maps.clear()
        _atomic_npy(partial / "gt_poses.npy", gt)
        _atomic_json(partial / "meta.json", json.loads(json.dumps(meta, default=str)))
        (partial / "done.npy").unlink()
        if final.exists():  # a broken leftover without meta.json
            shutil.rmtree(final)
        os.replace(partial, final)
    return CachedSequence(final)
