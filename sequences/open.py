"""``open_sequence``: one call for every supported layout, with format detection.

Detection, for a path P (``format=`` or ``format:`` in sequence.yaml skips it):
1. P is a video file (mp4/avi/mov/mkv/...)               → video
2. P is a ``sequence.yaml`` or ``rgb.txt``                 → its folder (steps 3–6)
3. folder with ``sequence.yaml`` stating ``format``        → that format
4. folder with ``rgb.txt`` (or sequence.yaml naming ``rgb`` list) → TUM layout
5. folder with ``image_0/`` … ``image_3/``                 → KITTI odometry
6. folder with image files                                 → image folder
Anything else is a ``SequenceError`` saying what was looked for (and suggesting sub-folders or
videos inside P that would open).
"""

from __future__ import annotations

import os
from pathlib import Path

from sequences.base import Sequence, SequenceOptions, build_sequence
from sequences.descriptor import DESCRIPTOR_NAME, SequenceDescriptor, read_descriptor
from sequences.errors import SequenceError


def detect_format(path: str | os.PathLike) -> tuple[str, Path, SequenceDescriptor]:
    """(format, root, descriptor) for a path; root is the folder (or the video file)."""
    from sequences.folder import has_images
    from sequences.kitti import is_kitti_folder
    from sequences.video import is_video

    p = Path(path)
    if not p.exists():
        raise SequenceError(f"{p}: no such file or folder")
    if p.is_file():
        if is_video(p):
            desc_file = p.parent / DESCRIPTOR_NAME
            desc = read_descriptor(desc_file) if desc_file.exists() else SequenceDescriptor()
            return "video", p, desc
        if p.name in (DESCRIPTOR_NAME, "rgb.txt"):
            p = p.parent
        else:
            raise SequenceError(
                f"{p}: unknown sequence format: a file must be a video ({', '.join(_video_exts())}), "
                f"a sequence.yaml or an rgb.txt; or open the folder that holds the sequence"
            )
    desc_file = p / DESCRIPTOR_NAME
    desc = read_descriptor(desc_file) if desc_file.exists() else SequenceDescriptor()
    if desc.format is not None:
        if desc.format == "video":
            if not desc.rgb:
                raise SequenceError(f"{desc_file}: format video needs 'rgb: <video file>'")
            return "video", p / desc.rgb, desc
        return desc.format, p, desc
    if (p / "rgb.txt").is_file() or (desc.rgb and (p / desc.rgb).is_file()):
        return "tum", p, desc
    if is_kitti_folder(p):
        return "kitti", p, desc
    if has_images(p) or (desc.rgb and (p / desc.rgb).is_dir()):
        return "folder", p, desc
    raise SequenceError(_unknown_folder_message(p))


def _video_exts():
    from sequences.video import VIDEO_EXTENSIONS

    return VIDEO_EXTENSIONS


def _unknown_folder_message(p: Path) -> str:
    from sequences.folder import has_images
    from sequences.video import is_video

    hints = []
    try:
        for child in sorted(p.iterdir()):
            if child.is_file() and is_video(child):
                hints.append(str(child))
            elif child.is_dir() and ((child / "rgb.txt").exists() or has_images(child)):
                hints.append(str(child))
    except PermissionError:
        pass
    msg = (
        f"{p}: unknown sequence format: expected rgb.txt (TUM layout), image_0/ or image_2/ (KITTI), "
        f"image files, or a sequence.yaml stating the format"
    )
    if hints:
        msg += "; these inside it would open: " + ", ".join(hints[:5])
    return msg


def open_sequence(path: str | os.PathLike, **options) -> Sequence:
    """Open a sequence folder or video and return a lazily-read ``Sequence``.

    Options (all keyword; defaults and meaning in ``sequences.base.SequenceOptions``):
    ``depth_scale`` raw depth units per metre; ``K`` RGB intrinsics (3x3 or [fx, fy, cx, cy]) at the
    source resolution, with ``distortion``; ``size=(W, H)`` output resolution (K follows) and
    ``crop`` ("center" | "none" | (x0, y0, w, h)); ``register_depth`` (warp unregistered depth into
    the RGB camera, default True); ``load_depth``; ``image_dtype`` ("uint8" | "float32");
    ``skip_unreadable``; ``max_diff`` (RGB-depth association, 0.02 s); ``fov_deg`` (intrinsics
    guess); ``fps``; ``start``/``end``/``stride`` (frame selection); ``groundtruth`` (a GT file);
    ``gt_max_gap``; ``format`` (skip detection); ``kitti_camera``; ``depth_invalid``.

    Every problem with the input is a ``SequenceError`` naming the file (and line) or the value.
    """
    opts = SequenceOptions.from_kwargs(**options)
    if opts.format is not None:
        p = Path(path)
        if not p.exists():
            raise SequenceError(f"{p}: no such file or folder")
        root = p.parent if p.is_file() and opts.format != "video" else p
        desc_file = (root.parent if root.is_file() else root) / DESCRIPTOR_NAME
        desc = read_descriptor(desc_file) if desc_file.exists() else SequenceDescriptor()
        fmt = opts.format
        if fmt == "video" and root.is_dir():
            if not desc.rgb:
                raise SequenceError(f"{root}: format video needs a video file path (or 'rgb:' in sequence.yaml)")
            root = root / desc.rgb
    else:
        fmt, root, desc = detect_format(path)
    if fmt == "tum":
        from sequences.tum import open_tum as opener
    elif fmt == "kitti":
        from sequences.kitti import open_kitti as opener
    elif fmt == "folder":
        from sequences.folder import open_folder as opener
    else:
        from sequences.video import open_video as opener
    return build_sequence(opener(root, desc, opts), opts)
