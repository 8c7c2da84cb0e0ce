"""Predict depth for a whole list of frames and write them to a folder (what ``scvo depth`` runs).

Layout of ``out_dir``::

    depth_info.yaml        png_scale (depth = png / png_scale), units, size asked for ('input',
                           'model' or [W, H]), map_size [W, H], K of the maps, model config, source
    depth/<frame_id>.png   16-bit depth x png_scale, 0 = invalid
    preview/<frame_id>.jpg colourised inverse depth (per-frame normalised)

Resumable: frames whose PNG and preview both exist are skipped (files are written atomically, so an
existing file is complete). A resumed run must use the same png_scale, output size and checkpoint
(``checkpoint_sha256`` in ``info``) as the folder's depth_info.yaml, or it is refused.

This module knows nothing of ``sequences``: the caller passes frame ids and a loader.
"""

from __future__ import annotations

import os
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from depth.depth_io import colorize_depth, default_png_scale, depth_to_png16, write_image_atomic

INFO_NAME = "depth_info.yaml"


@dataclass
class FolderSummary:
    written: int
    skipped_existing: int
    info_path: Path


def _read_info(info_path: Path) -> dict:
    import yaml

    try:
        data = yaml.safe_load(info_path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ValueError(f"{info_path}: not valid YAML ({exc}); remove it or use --overwrite") from None
    if not isinstance(data, dict):
        raise ValueError(f"{info_path}: expected a mapping")
    return data


def _write_info(info_path: Path, meta: dict) -> None:
    import json

    import yaml

    # through JSON: tuples, numpy scalars and paths from callers' dicts become plain YAML
    meta = json.loads(json.dumps({k: v for k, v in meta.items() if v is not None}, default=_plain))
    tmp = info_path.with_name(f".{INFO_NAME}.tmp")
    tmp.write_text(yaml.safe_dump(meta, sort_keys=False))
    os.replace(tmp, info_path)


def _plain(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return str(x)


def file_sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file (what identifies the checkpoint a folder was made with)."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _check_resume(info_path: Path, info: dict) -> None:
    old = _read_info(info_path)
    old_sha, new_sha = old.get("checkpoint_sha256"), info.get("checkpoint_sha256")
    if old_sha and new_sha and old_sha != new_sha:
        raise ValueError(
            f"{info_path.parent}: this folder holds depth from checkpoint {old.get('checkpoint', '?')} "
            f"(sha256 {old_sha[:12]}), not from {info.get('checkpoint', '?')} (sha256 {new_sha[:12]}): resuming "
            "would mix two models' maps; use another output folder or --overwrite"
        )
    if new_sha and not old_sha and old.get("checkpoint") and old.get("checkpoint") != info.get("checkpoint"):
        raise ValueError(
            f"{info_path.parent}: this folder holds depth from checkpoint {old['checkpoint']}, not "
            f"{info.get('checkpoint', '?')}; use another output folder or --overwrite"
        )
    for key in ("png_scale", "size"):
        if key in old and old[key] != info[key]:
            raise ValueError(
                f"{info_path}: this folder holds depth with {key}={old[key]!r}, the new run would write "
                f"{info[key]!r}; use another output folder or --overwrite"
            )


def write_depth_folder(
    predictor,
    frame_ids: Sequence[str],
    load_frame: Callable[[int], tuple[np.ndarray, np.ndarray | None]],
    out_dir: str | os.PathLike,
    *,
    out_size: tuple[int, int] | str | None = None,
    png_scale: float | None = None,
    batch_size: int = 4,
    overwrite: bool = False,
    info: dict | None = None,
    progress: bool = True,
) -> FolderSummary:
    """Run ``predictor`` (a ``depth.DepthPredictor``) over frames and write the folder layout above.

    ``load_frame(i)`` returns frame i's (image (H, W, 3), K (3, 3) or None). ``out_size`` (W, H) of
    the written maps, default each frame's own size ('model' for the network's). ``png_scale``
    defaults to ``default_png_scale(max_depth)``. ``info``: extra entries for depth_info.yaml
    (source sequence, checkpoint, ...).
    """
    import cv2
    from tqdm import tqdm

    from scvo_base.config import config_to_dict

    out_dir = Path(out_dir)
    ids = [str(f) for f in frame_ids]
    bad = [f for f in ids if not f or "/" in f or f.startswith(".")]
    if bad:
        raise ValueError(f"frame ids must be plain file names, got {bad[:3]!r}")
    if len(set(ids)) != len(ids):
        raise ValueError("frame ids must be unique (they name the output files)")
    cfg = predictor.model_config
    scale = default_png_scale(cfg.max_depth) if png_scale is None else float(png_scale)
    if not scale > 0:
        raise ValueError(f"png_scale must be > 0, got {png_scale!r}")
    if cfg.max_depth * scale > 65535:
        raise ValueError(f"png_scale {scale:g} saturates 16 bits below max_depth {cfg.max_depth:g}")
    if int(batch_size) < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size!r}")

    depth_dir, preview_dir = out_dir / "depth", out_dir / "preview"
    depth_dir.mkdir(parents=True, exist_ok=True)
    preview_dir.mkdir(parents=True, exist_ok=True)
    size_entry = list(out_size) if isinstance(out_size, (tuple, list)) else (out_size or "input")
    meta = {
        "png_scale": scale if not float(scale).is_integer() else int(scale),
        "depth_from_png": "depth = png / png_scale (0 = invalid)",
        "units": "network units: scale-consistent across the sequence, not metric",
        "size": size_entry,
        "frames": len(ids),
        "model_config": config_to_dict(cfg),
        **(info or {}),
    }
    info_path = out_dir / INFO_NAME
    if info_path.exists() and not overwrite:
        _check_resume(info_path, meta)
        old = _read_info(info_path)
        meta.setdefault("K", old.get("K"))
        meta.setdefault("map_size", old.get("map_size"))
    _write_info(info_path, meta)  # now, so an interrupted run is still checked on resume

    def done(fid: str) -> bool:
        return (depth_dir / f"{fid}.png").exists() and (preview_dir / f"{fid}.jpg").exists()

    todo = [i for i, fid in enumerate(ids) if overwrite or not done(fid)]
    first_K = None
    def write(fid: str, depth: np.ndarray) -> None:
        write_image_atomic(depth_dir / f"{fid}.png", depth_to_png16(depth, scale))
        write_image_atomic(preview_dir / f"{fid}.jpg", colorize_depth(depth), [cv2.IMWRITE_JPEG_QUALITY, 90])

    # PNG/JPEG encoding (cv2 releases the GIL) overlaps with the next batch's inference
    pending: list[Future] = []
    bar = tqdm(total=len(todo), unit="frame", desc="depth", disable=not progress)
    try:
        with ThreadPoolExecutor(max_workers=1) as pool:
            for start in range(0, len(todo), int(batch_size)):
                idx = todo[start : start + int(batch_size)]
                frames = [load_frame(i) for i in idx]
                # one predictor call per run of equally sized frames (sizes rarely change mid-sequence)
                groups: dict[tuple, list[int]] = {}
                for j, (img, _) in enumerate(frames):
                    groups.setdefault(np.shape(img), []).append(j)
                for members in groups.values():
                    imgs = [frames[j][0] for j in members]
                    Ks = [frames[j][1] for j in members]
                    K = None if any(k is None for k in Ks) else np.stack(Ks)
                    pred = predictor.predict(imgs, K=K, out_size=out_size)
                    for row, j in enumerate(members):
                        pending.append(pool.submit(write, ids[idx[j]], pred.depth[row]))
                        if first_K is None and pred.K is not None:
                            first_K = pred.K[row]
                        meta.setdefault("map_size", [int(pred.depth.shape[2]), int(pred.depth.shape[1])])
                # at most one batch of writes in flight; a failed write stops the run here
                while len(pending) > len(idx):
                    pending.pop(0).result()
                bar.update(len(idx))
            for fut in pending:
                fut.result()
    finally:
        bar.close()
    if first_K is not None:
        meta["K"] = np.asarray(first_K, dtype=np.float64).round(6).tolist()  # of the written maps
    _write_info(info_path, meta)
    return FolderSummary(written=len(todo), skipped_existing=len(ids) - len(todo), info_path=info_path)
