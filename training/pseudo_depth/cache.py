"""Pseudo-depth computed once per frame and cached on disk, resumable.

Layout of one cache (one sequence, one teacher)::

    <dir>/manifest.json      teacher name and settings, the sequence, its image size and K, storage size
    <dir>/<frame_id>.npy     float16 (H, W) depth-like map (larger = farther, median 1), covering the
                             whole image as the sequence opened it, at the manifest's storage size

``<dir>`` is ``<cache_dir>/<sequence name>-<hash of its path>/<teacher>/``; ``cache_dir`` defaults to
the user's cache folder (``$SCVO_CACHE_DIR/pseudo_depth``, else ``$XDG_CACHE_HOME/scvo/pseudo_depth``,
else ``~/.cache/scvo/pseudo_depth``), so input folders are only read (read-only datasets work) and
nothing is written into them. A cache made beside the sequence by earlier versions
(``<sequence>/pseudo_depth_cache/<teacher>/``, ``<video>.pseudo_depth_cache/``) is still used when it
holds a manifest. Every file is written atomically (temporary name, then rename), so an interrupted
run leaves only whole files and a rerun computes just the frames that are missing; the manifest is
written with the first map, so a command that fails before computing anything leaves nothing.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from depth.geometry import scale_intrinsics

MANIFEST = "manifest.json"
FORMAT = "scvo-pseudo-depth-1"


class PseudoDepthMissing(ValueError):
    """Training needs pseudo-depth that was never computed; the message says how many and how to fix."""


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._") or "sequence"


def check_frame_id(frame_id: str) -> str:
    if not frame_id or frame_id in (".", "..") or "/" in frame_id or "\\" in frame_id or "\0" in frame_id:
        raise ValueError(f"frame id {frame_id!r} cannot be used as a file name for the pseudo-depth cache")
    return frame_id


def default_cache_dir() -> Path:
    """The user's pseudo-depth cache root (see the module docstring)."""
    env = os.environ.get("SCVO_CACHE_DIR")
    if env:
        return Path(env) / "pseudo_depth"
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "scvo" / "pseudo_depth"


def legacy_cache_directory(seq_path: str | os.PathLike, teacher_name: str) -> Path:
    """Where earlier versions cached beside the sequence (read if present, never created)."""
    seq_path = Path(seq_path)
    if seq_path.is_dir():
        return seq_path / "pseudo_depth_cache" / teacher_name
    return seq_path.parent / f"{seq_path.name}.pseudo_depth_cache" / teacher_name


def cache_directory(seq_path: str | os.PathLike, seq_name: str, teacher_name: str, cache_dir: str | os.PathLike = "") -> Path:
    """Where the pseudo-depth of one sequence from one teacher lives (see the module docstring)."""
    seq_path = Path(seq_path)
    if not cache_dir:
        legacy = legacy_cache_directory(seq_path, teacher_name)
        if (legacy / MANIFEST).is_file():
            return legacy
        cache_dir = default_cache_dir()
    digest = hashlib.sha1(str(seq_path.resolve()).encode()).hexdigest()[:8]
    return Path(cache_dir) / f"{_safe_name(seq_name)}-{digest}" / teacher_name


def _atomic_write_bytes(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


class PseudoDepthCache:
    """One teacher's cached maps for one sequence."""

    def __init__(self, directory: str | os.PathLike, teacher_name: str = ""):
        self.directory = Path(directory)
        self.teacher_name = teacher_name or self.directory.name

    # --- manifest ---------------------------------------------------------------------------------

    @property
    def manifest_path(self) -> Path:
        return self.directory / MANIFEST

    def read_manifest(self) -> dict | None:
        try:
            data = json.loads(self.manifest_path.read_text())
        except FileNotFoundError:
            return None
        except json.JSONDecodeError as exc:
            raise ValueError(f"{self.manifest_path}: not valid JSON ({exc})") from None
        if data.get("format") != FORMAT:
            raise ValueError(f"{self.manifest_path}: not a pseudo-depth manifest of format {FORMAT}")
        return data

    def write_manifest(self, manifest: dict) -> None:
        self.directory.mkdir(parents=True, exist_ok=True)
        text = json.dumps({"format": FORMAT, **manifest}, indent=1)
        _atomic_write_bytes(self.manifest_path, lambda f: f.write(text.encode()))

    def storage_geometry(self) -> tuple[tuple[int, int], np.ndarray]:
        """(W, H) of the stored maps and the intrinsics K they are aligned with."""
        m = self.read_manifest()
        if m is None:
            raise ValueError(f"{self.directory}: no {MANIFEST} (not a pseudo-depth cache)")
        w, h = m["image_size"]
        sw, sh = m["storage_size"]
        K = scale_intrinsics(np.asarray(m["K"], dtype=np.float64), sw / w, sh / h)
        return (int(sw), int(sh)), K

    # --- frames -----------------------------------------------------------------------------------

    def path(self, frame_id: str) -> Path:
        return self.directory / f"{check_frame_id(frame_id)}.npy"

    def has(self, frame_id: str) -> bool:
        return self.path(frame_id).is_file()

    def missing(self, frame_ids) -> list[str]:
        """The frame ids (in the given order) that have no cached map."""
        try:
            present = {p.name for p in os.scandir(self.directory) if p.name.endswith(".npy")}
        except FileNotFoundError:
            present = set()
        return [f for f in frame_ids if f"{check_frame_id(f)}.npy" not in present]

    def require(self, frame_ids, hint: str = "") -> None:
        """Raise PseudoDepthMissing naming the count and the first missing frames, if any are missing."""
        frame_ids = list(frame_ids)
        miss = self.missing(frame_ids)
        if miss:
            first = ", ".join(miss[:5]) + (", ..." if len(miss) > 5 else "")
            raise PseudoDepthMissing(
                f"{len(miss)} of {len(frame_ids)} frames have no pseudo-depth for teacher "
                f"{self.teacher_name} in {self.directory}; first missing: {first}"
                + (f"; run `{hint}`" if hint else "")
            )

    def save(self, frame_id: str, depth_like: np.ndarray) -> None:
        arr = np.asarray(depth_like, dtype=np.float16)
        if arr.ndim != 2:
            raise ValueError(f"pseudo-depth for {frame_id!r} must be (H, W), got {arr.shape}")
        self.directory.mkdir(parents=True, exist_ok=True)
        _atomic_write_bytes(self.path(frame_id), lambda f: np.save(f, arr))

    def load(self, frame_id: str) -> np.ndarray:
        """The cached map of ``frame_id`` as float32 (H, W)."""
        p = self.path(frame_id)
        try:
            return np.load(p, allow_pickle=False).astype(np.float32)
        except FileNotFoundError:
            raise PseudoDepthMissing(f"{p}: no pseudo-depth for frame {frame_id!r} (teacher {self.teacher_name})") from None
        except ValueError as exc:
            raise ValueError(f"{p}: unreadable pseudo-depth ({exc})") from None

    def clear(self) -> None:
        """Remove the cached maps and the manifest (nothing else in the folder)."""
        if self.directory.is_dir():
            for p in self.directory.iterdir():
                if p.suffix == ".npy" or p.name == MANIFEST:
                    p.unlink()


@dataclass
class PseudoDepthRun:
    directory: Path
    computed: int
    skipped: int  # already cached

    @property
    def total(self) -> int:
        return self.computed + self.skipped


def _resize_map(x: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    if (x.shape[1], x.shape[0]) == size:
        return x
    shrink = size[0] * size[1] < x.shape[0] * x.shape[1]
    return cv2.resize(x, size, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def _manifest_for(seq, teacher, storage_size) -> dict:
    w, h = (int(v) for v in seq.size)
    return {
        "teacher": teacher.name,
        "settings": teacher.settings(),
        "sequence": str(Path(seq.path).resolve()),
        "image_size": [w, h],
        "K": np.asarray(seq.K, dtype=np.float64).tolist(),
        "storage_size": [int(storage_size[0]), int(storage_size[1])],
        "dtype": "float16",
        "layout": "<frame_id>.npy (H, W) depth-like: larger = farther, median 1",
    }


def _differences(old: dict, new: dict) -> list[str]:
    keys = ("teacher", "settings", "image_size", "storage_size")
    diffs = [k for k in keys if old.get(k) != new.get(k)]
    if not np.allclose(np.asarray(old.get("K"), float), np.asarray(new["K"], float), atol=1e-6):
        diffs.append("K")
    return diffs


def compute_pseudo_depth(seq, teacher, cache: PseudoDepthCache, *, storage_size: tuple[int, int] | None = None,
                         overwrite: bool = False, progress: bool = True) -> PseudoDepthRun:
    """Run ``teacher`` on every frame of ``seq`` that ``cache`` lacks; frames already done are skipped.

    A cache made with other settings (teacher, kind, model file, sequence size or K) is an error
    unless ``overwrite`` (which deletes the old maps first).
    """
    from tqdm import tqdm

    size = tuple(int(v) for v in (storage_size or seq.size))
    if len(size) != 2 or min(size) <= 0:
        raise ValueError(f"pseudo-depth storage size must be (W, H) > 0, got {storage_size}")
    manifest = _manifest_for(seq, teacher, size)
    old = cache.read_manifest()
    if old is not None and _differences(old, manifest):
        if not overwrite:
            raise ValueError(
                f"{cache.directory} holds pseudo-depth made with different "
                f"{', '.join(_differences(old, manifest))}; pass --overwrite (overwrite=True) to replace it, "
                "or use another cache dir / teacher name"
            )
    frame_ids = [check_frame_id(seq.frame_id(i)) for i in range(len(seq))]
    todo = frame_ids if overwrite else cache.missing(frame_ids)
    bound = teacher.for_sequence(seq)  # a teacher that cannot serve this sequence fails before any write
    if hasattr(bound, "missing"):  # a folder teacher: every map must exist before anything is written
        absent = bound.missing(todo)
        if absent:
            first = ", ".join(absent[:5]) + (", ..." if len(absent) > 5 else "")
            raise ValueError(
                f"{len(absent)} of {len(frame_ids)} frames have no map in {bound.folder} "
                f"(teacher {teacher.name}); first missing: {first}"
            )
    todo_set = set(todo)
    indices = [i for i, f in enumerate(frame_ids) if f in todo_set]
    started = False
    for i in tqdm(indices, desc=f"pseudo-depth {teacher.name} {seq.name}", unit="frame", disable=not progress or not indices):
        image = seq[i].image if bound.needs_image else None
        depth_like = bound.predict(image, frame_ids[i])
        if not started:  # the first map exists: now the cache may be (re)started on disk
            _start(cache, manifest, overwrite)
            started = True
        cache.save(frame_ids[i], _resize_map(depth_like, size))
    if not started and old is None:
        _start(cache, manifest, overwrite)  # nothing to compute (an empty todo): still a valid cache
    return PseudoDepthRun(cache.directory, computed=len(indices), skipped=len(frame_ids) - len(indices))


def _start(cache: PseudoDepthCache, manifest: dict, overwrite: bool) -> None:
    try:
        if overwrite:
            cache.clear()
        cache.write_manifest(manifest)
    except OSError as exc:
        raise OSError(
            exc.errno, f"cannot write pseudo-depth to {cache.directory} ({exc.strerror or exc}); use --cache-dir DIR"
        ) from None
