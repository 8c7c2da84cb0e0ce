"""TUM RGB-D layout (also BONN, 7-Scenes excerpts, ``scvo synth`` output, any described folder).

A folder with ``rgb.txt`` (and optionally ``depth.txt``, ``groundtruth.txt``, ``mask.txt``,
``cam.txt``, ``sequence.yaml``). List files hold ``timestamp path`` lines, ``#`` comments, and
optionally a header line such as ``timestamp filename`` before the data. RGB and depth are paired
as TUM's ``associate.py`` does (nearest timestamps within ``max_diff`` = 0.02 s, closest pairs
first, each frame used once); only paired frames are kept (``load_depth=False`` keeps every RGB
frame and ignores depth).

Depth units: option > sequence.yaml > dataset rule (TUM/BONN 5000, 7-Scenes 1000) > a depth.txt
comment that says "millimetres" (1000) > the TUM default 5000.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sequences.base import FileImages, SequenceIndex, SequenceOptions, read_ground_truth
from sequences.camera import resolve_sensor
from sequences.descriptor import SequenceDescriptor
from sequences.errors import SequenceError
from sequences.intrinsics import dataset_camera_for_path, read_K_file
from sequences.trajectory import associate_timestamps

TUM_DEPTH_SCALE = 5000.0
# RGB frames without a depth map within max_diff are dropped; real TUM lists leave a few (fr1_xyz: 6 of
# 798, silently). More than WARN_ unpaired is reported; more than MAX_ is a depth.txt that does not
# cover the sequence: an error.
WARN_UNPAIRED_FRACTION = 0.01
MAX_UNPAIRED_FRACTION = 0.5


@dataclass
class ListFile:
    """A parsed ``timestamp path`` list."""

    path: Path
    timestamps: np.ndarray  # (N,) float64
    files: list[str]  # as written in the file
    linenos: list[int]  # 1-based line of each entry
    comments: list[str]  # '#' comment lines (without '#'), e.g. to detect stated units

    def resolved(self, root: Path) -> list[str]:
        return [str(root / f) if not Path(f).is_absolute() else f for f in self.files]


def read_list_file(path: str | Path, *, require_increasing: bool = True) -> ListFile:
    """Parse a TUM list file; errors name the file and line."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SequenceError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise SequenceError(f"{path}: is a folder, expected a list file of 'timestamp path' lines") from None
    except UnicodeDecodeError:
        raise SequenceError(f"{path}: not a text file (expected 'timestamp path' lines)") from None
    stamps, files, linenos, comments = [], [], [], []
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            comments.append(s[1:].strip())
            continue
        parts = s.split(maxsplit=1)
        try:
            t = float(parts[0])
        except ValueError:
            if not stamps and len(parts) == 2 and not any(c.isdigit() for c in parts[0]):
                continue  # a header such as "timestamp filename" before the data
            raise SequenceError(f"{path}:{lineno}: expected 'timestamp path', the timestamp is not a number: {s[:80]!r}") from None
        if len(parts) < 2:
            raise SequenceError(f"{path}:{lineno}: expected 'timestamp path', got only {s[:80]!r}")
        if not np.isfinite(t):
            raise SequenceError(f"{path}:{lineno}: timestamp is not finite: {s[:80]!r}")
        stamps.append(t)
        files.append(parts[1].strip())
        linenos.append(lineno)
    out = ListFile(path, np.asarray(stamps, dtype=np.float64), files, linenos, comments)
    if require_increasing:
        bad = np.flatnonzero(np.diff(out.timestamps) <= 0)
        if len(bad):
            k = bad[0] + 1
            raise SequenceError(
                f"{path}:{linenos[k]}: timestamp {stamps[k]:.6f} is not after the previous one "
                f"({stamps[k - 1]:.6f} on line {linenos[k - 1]}): timestamps must increase"
            )
    return out


def associate_lists(rgb: ListFile, depth: ListFile, max_diff: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """RGB-depth pairs as TUM's associate.py finds them: index arrays (i_rgb, i_depth), by i_rgb."""
    return associate_timestamps(rgb.timestamps, depth.timestamps, max_diff)


_MM_RX = re.compile(r"millimet(er|re)s?|\bin mm\b|\bmm\b")
_INVALID_RX = re.compile(r"(\d+)\s*=\s*invalid")


def _stated_depth_units(depth_list: ListFile) -> tuple[float | None, tuple[float, ...]]:
    """Depth units stated in depth.txt comments: "millimetres" -> 1000; "65535 = invalid" -> (65535,)."""
    text = " ".join(depth_list.comments).lower()
    scale = 1000.0 if _MM_RX.search(text) else None
    invalid = tuple(float(m.group(1)) for m in _INVALID_RX.finditer(text) if m.group(1) != "0")
    return scale, invalid


def _pick(root: Path, desc: SequenceDescriptor, key: str, default: str) -> Path | None:
    """The file a descriptor key names (explicit null disables it), else the default if present."""
    if desc.has(key):
        v = getattr(desc, key)
        return None if v is None else root / v
    p = root / default
    return p if p.exists() else None


def open_tum(root: Path, desc: SequenceDescriptor, opts: SequenceOptions) -> SequenceIndex:
    rgb_file = _pick(root, desc, "rgb", "rgb.txt")
    if rgb_file is None or not rgb_file.exists():
        what = rgb_file if rgb_file is not None else root / "rgb.txt"
        raise SequenceError(f"{what}: file not found (a TUM-layout folder lists its images in rgb.txt as 'timestamp path' lines)")
    rgb = read_list_file(rgb_file)
    if len(rgb.timestamps) == 0:
        raise SequenceError(f"{rgb_file}: lists no images (an empty sequence)")
    info: dict = {"rgb_list": str(rgb_file), "rgb_listed": len(rgb.files)}

    depth_file = _pick(root, desc, "depth", "depth.txt") if opts.load_depth else None
    stated_scale, stated_invalid = None, ()
    timestamps = rgb.timestamps
    image_paths = rgb.resolved(root)
    depth_paths = None
    if depth_file is not None:
        if not depth_file.exists():
            raise SequenceError(f"{depth_file}: file not found (named by {desc.path})")
        depth = read_list_file(depth_file)
        ia, ib = associate_lists(rgb, depth, opts.max_diff)
        info.update(depth_list=str(depth_file), depth_listed=len(depth.files), associated=len(ia), max_diff_s=opts.max_diff)
        if len(ia) == 0:
            raise SequenceError(
                f"{rgb_file}: no image has a depth map in {depth_file} within {opts.max_diff} s "
                f"(RGB t = {rgb.timestamps[0]:.3f}..{rgb.timestamps[-1]:.3f}, depth t = "
                f"{depth.timestamps[0]:.3f}..{depth.timestamps[-1]:.3f}); pass load_depth=False to read RGB only"
                if len(depth.timestamps) else f"{depth_file}: lists no depth maps"
            )
        dropped = len(rgb.files) - len(ia)
        if dropped > MAX_UNPAIRED_FRACTION * len(rgb.files):
            raise SequenceError(
                f"{depth_file}: only {len(ia)} of the {len(rgb.files)} images in {rgb_file.name} have a depth map "
                f"within {opts.max_diff} s ({len(depth.files)} listed, t = {depth.timestamps[0]:.3f}.."
                f"{depth.timestamps[-1]:.3f}); {dropped} frames would be dropped. Complete {depth_file.name}, "
                "or read RGB only (load_depth=False; scvo run --depth net, scvo depth)"
            )
        if dropped > WARN_UNPAIRED_FRACTION * len(rgb.files):
            warnings.warn(
                f"{depth_file}: {dropped} of the {len(rgb.files)} images in {rgb_file.name} have no depth map within "
                f"{opts.max_diff} s and are dropped ({len(ia)} frames left)", stacklevel=3,
            )
        timestamps = rgb.timestamps[ia]
        image_paths = [image_paths[i] for i in ia]
        dp = depth.resolved(root)
        depth_paths = [dp[i] for i in ib]
        stated_scale, stated_invalid = _stated_depth_units(depth)

    mask_paths = None
    mask_file = _pick(root, desc, "masks", "mask.txt")
    if mask_file is not None:
        if not mask_file.exists():
            raise SequenceError(f"{mask_file}: file not found (named by {desc.path})")
        masks = read_list_file(mask_file)
        im, jm = associate_timestamps(timestamps, masks.timestamps, opts.max_diff)
        mp = masks.resolved(root)
        mask_paths = [None] * len(timestamps)
        for i, j in zip(im, jm):
            mask_paths[i] = mp[j]
        info.update(mask_list=str(mask_file), frames_with_mask=len(im))

    dataset = dataset_camera_for_path(root)
    cam_txt = root / "cam.txt"
    folder_K = [("cam.txt", read_K_file(cam_txt) if cam_txt.exists() else None)]
    hints = [(f"{depth_file}: comment states millimetres", stated_scale)] if depth_file is not None else []
    sensor = resolve_sensor(
        opts, desc, dataset, folder_K, has_depth=depth_paths is not None,
        depth_scale_hints=hints, default_depth_scale=("TUM default (5000 per metre)", TUM_DEPTH_SCALE),
    )
    if depth_paths is not None and stated_invalid and not desc.depth_invalid and not opts.depth_invalid:
        sensor.depth_invalid = tuple(sorted(set(sensor.depth_invalid) | set(stated_invalid)))

    gt, gt_file = _ground_truth(root, desc, opts)
    return SequenceIndex(
        format="tum", path=root, name=desc.name or root.name, timestamps=timestamps,
        images=FileImages(image_paths), sensor=sensor, depth_paths=depth_paths, mask_paths=mask_paths,
        ground_truth=gt, gt_file=gt_file, info=info,
    )


def _ground_truth(root: Path, desc: SequenceDescriptor, opts: SequenceOptions):
    if opts.groundtruth is not None:
        gt_file = Path(opts.groundtruth)
        if not gt_file.exists():
            raise SequenceError(f"{gt_file}: ground-truth file not found (option groundtruth)")
    else:
        gt_file = _pick(root, desc, "groundtruth", "groundtruth.txt")
        if gt_file is None:
            return None, None
        if not gt_file.exists():
            raise SequenceError(f"{gt_file}: file not found (named by {desc.path})")
    times = root / (desc.times or "times.txt")
    return read_ground_truth(gt_file, times if times.exists() else None), str(gt_file)
