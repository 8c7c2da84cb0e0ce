"""What a VO run writes in its output folder, and how: never over an earlier run's outputs unless
asked, each file complete or absent.

    DIR/config.yaml       the configuration that ran (vo.config.resolve; scvo_base.config.save_config)
    DIR/trajectory.txt    TUM, every tracked frame; appended live (an interrupted run leaves a valid
                          prefix), rewritten atomically with the optimised poses at the end
    DIR/keyframes.txt     TUM, the keyframes' optimised poses
    DIR/graph.json        keyframes (id, frame index, timestamp, reason, scale) and pose-graph edges
    DIR/mesh.ply, DIR/cloud.ply   the TSDF map (moving objects left out)
    DIR/mesh.png                  the map rendered headless from two views (scvo render)
    DIR/metrics.json      frames, frames_tracked, frames_lost, fps, timings_ms, ate/rpe, map, ...;
                          written last: a folder without it holds an unfinished run
    DIR/trajectory.png    estimate vs ground truth (or the estimate alone)
    DIR/run.rrd           with --rerun save (any path the user gives)

A folder that holds any of these is refused (``check_out_dir``) unless ``overwrite``, and then
they are removed first (``prepare_out_dir``), so a folder never mixes two runs. Every file but the
live trajectory is written under a temporary name and renamed when complete (``atomic_output``);
a failed write (a full disk) removes the temporary file and raises one ``OutputWriteError`` line.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
from pathlib import Path

from scvo_base.jsonio import jsonable

TRAJECTORY = "trajectory.txt"
KEYFRAMES = "keyframes.txt"
GRAPH = "graph.json"
MESH = "mesh.ply"
CLOUD = "cloud.ply"
METRICS = "metrics.json"
CONFIG = "config.yaml"
PLOT = "trajectory.png"
MESH_PNG = "mesh.png"  # the map ray-cast from two views (vo.mesh_render)
RUN_OUTPUTS = (CONFIG, TRAJECTORY, KEYFRAMES, GRAPH, MESH, CLOUD, PLOT, MESH_PNG, METRICS)
_PARTIAL = ".partial"  # temporary names: DIR/.<name>.partial<suffix> (and <name>.tmp of other writers)


class OutputWriteError(OSError):
    """An output could not be written (disk full, permissions); the message is one line."""


class OutputExistsError(FileExistsError):
    """The output folder holds an earlier run's outputs and overwriting was not asked for."""


def existing_outputs(out_dir: str | os.PathLike) -> list[str]:
    """The run outputs (``RUN_OUTPUTS``) already in ``out_dir``."""
    out = Path(out_dir)
    return [name for name in RUN_OUTPUTS if (out / name).exists()]


def check_out_dir(out_dir: str | os.PathLike, overwrite: bool = False) -> None:
    """Refuse (``OutputExistsError``) a folder holding a run's outputs unless ``overwrite``; a path
    that exists and is not a folder is refused too. Writes nothing."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{out}: exists and is not a directory")
    found = existing_outputs(out) if out.is_dir() else []
    if found and not overwrite:
        raise OutputExistsError(
            f"{out}: holds the outputs of an earlier run ({', '.join(found)}): pass --overwrite to replace "
            "them, or choose another --out"
        )


def prepare_out_dir(out_dir: str | os.PathLike, overwrite: bool = False) -> Path:
    """The output folder, created; with ``overwrite`` an earlier run's outputs (and any partial
    files) are removed first, so the folder never mixes two runs."""
    check_out_dir(out_dir, overwrite)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for name in existing_outputs(out):
        (out / name).unlink()
    remove_partials(out)
    return out


def remove_partials(out_dir: str | os.PathLike) -> None:
    """Delete temporary files a failed write left (``atomic_output``'s and ``<name>.tmp``)."""
    out = Path(out_dir)
    for name in RUN_OUTPUTS:
        stem, suffix = os.path.splitext(name)
        for p in (out / f".{stem}{_PARTIAL}{suffix}", out / f"{name}.tmp"):
            with contextlib.suppress(FileNotFoundError):
                p.unlink()


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, quiet_native: bool = False):
    """Yields a temporary path beside ``path`` (same extension, so writers that pick the format by
    it work); renamed to ``path`` when the block succeeds, removed when it fails. A failure raises
    ``OutputWriteError`` naming ``path``. ``quiet_native``: silence C-level stderr meanwhile
    (Open3D's RPly prints a line per failed write)."""
    path = Path(path)
    stem, suffix = os.path.splitext(path.name)
    tmp = path.with_name(f".{stem}{_PARTIAL}{suffix}")
    try:
        with _native_stderr_silenced() if quiet_native else contextlib.nullcontext():
            yield tmp
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError) and not isinstance(exc, OutputWriteError):
            raise OutputWriteError(f"{path}: could not be written ({describe_os_error(exc)})") from exc
        raise


def describe_os_error(exc: OSError) -> str:
    if exc.errno == errno.ENOSPC:
        return "no space left on device"
    if exc.errno is not None:
        return os.strerror(exc.errno).lower()
    return str(exc)


@contextlib.contextmanager
def _native_stderr_silenced():
    """Point file descriptor 2 at /dev/null (C libraries write there directly), then restore it."""
    import sys

    with contextlib.suppress(Exception):
        sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


_PLY_SIZES = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2, "uint16": 2,
              "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8}


def ply_complete(path: str | os.PathLike, list_length: int = 3) -> bool:
    """Is a binary PLY file as long as its header says? Open3D's writers report success even when
    the disk filled mid-write (RPly only prints "Failed writing"), so the file is checked.
    List properties (faces) are taken to hold ``list_length`` items (triangles)."""
    path = Path(path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(4096)
    except OSError:
        return False
    end = head.find(b"end_header\n")
    if not head.startswith(b"ply\n") or end < 0:
        return False
    expected = end + len(b"end_header\n")
    count, binary = 0, False
    for line in head[:end].decode("ascii", "replace").splitlines():
        words = line.split()
        if words[:1] == ["format"]:
            binary = len(words) > 1 and words[1].startswith("binary")
        elif words[:1] == ["element"] and len(words) == 3:
            count = int(words[2])
        elif words[:2] == ["property", "list"] and len(words) == 5:
            expected += count * (_PLY_SIZES[words[2]] + list_length * _PLY_SIZES[words[3]])
        elif words[:1] == ["property"] and len(words) == 3:
            expected += count * _PLY_SIZES[words[1]]
    return size >= end if not binary else size == expected


def write_json(path: str | os.PathLike, data: dict) -> None:
    """Write JSON atomically (NaN/Inf become null, ``scvo_base.jsonio.jsonable``)."""
    text = json.dumps(jsonable(data), indent=2, allow_nan=False) + "\n"
    with atomic_output(path) as tmp:
        tmp.write_text(text)


def write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_output(path) as tmp:
        tmp.write_text(text)


def peak_rss_mb() -> float | None:
    """Peak resident set size of this process (VmHWM, MiB), or None where /proc is missing."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024
    except OSError:
        pass
    return None
