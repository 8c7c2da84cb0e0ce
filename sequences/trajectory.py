"""Trajectories: a time-stamped list of camera-to-world poses, and the TUM / KITTI file formats.

A pose is T_world_cam (4x4, camera-to-world), as in TUM ground truth and KITTI `poses/NN.txt`.
TUM lines: ``timestamp tx ty tz qx qy qz qw`` (quaternion scalar last). KITTI lines: the top 3x4 of
T_world_cam row-major, one per frame, timestamps from a separate ``times.txt`` (or the frame index).
"""

from __future__ import annotations

import io
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sequences.errors import SequenceError

# scipy.spatial (Rotation, Slerp) takes longer to import than all the rest that `scvo eval` needs:
# it is imported where it is used (interpolation, writing), not to read and evaluate trajectories.


def quaternions_to_matrices(q_xyzw: np.ndarray) -> np.ndarray:
    """(N, 4) unit quaternions (x, y, z, w) -> (N, 3, 3) rotation matrices (Hamilton convention, as
    scipy's Rotation.from_quat)."""
    q = np.asarray(q_xyzw, dtype=np.float64).reshape(-1, 4)
    x, y, z, w = q.T
    R = np.empty((len(q), 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - z * w)
    R[:, 0, 2] = 2 * (x * z + y * w)
    R[:, 1, 0] = 2 * (x * y + z * w)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - x * w)
    R[:, 2, 0] = 2 * (x * z - y * w)
    R[:, 2, 1] = 2 * (y * z + x * w)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def rotation_angles(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> their rotation angles in radians, in [0, pi]:
    atan2(|axis part|, trace - 1), accurate for small and large angles alike."""
    R = np.asarray(R, dtype=np.float64)
    v = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    return np.arctan2(np.linalg.norm(v, axis=-1), np.trace(R, axis1=-2, axis2=-1) - 1.0)


@dataclass
class Trajectory:
    timestamps: np.ndarray  # (N,) float64 seconds, strictly increasing
    T_world_cam: np.ndarray  # (N, 4, 4) float64

    def __post_init__(self):
        self.timestamps = np.asarray(self.timestamps, dtype=np.float64).reshape(-1)
        self.T_world_cam = np.asarray(self.T_world_cam, dtype=np.float64).reshape(-1, 4, 4)
        if len(self.timestamps) != len(self.T_world_cam):
            raise SequenceError(
                f"trajectory has {len(self.timestamps)} timestamps but {len(self.T_world_cam)} poses"
            )

    def __len__(self) -> int:
        return len(self.timestamps)

    def __getitem__(self, idx) -> "Trajectory":
        idx = np.atleast_1d(np.arange(len(self))[idx])
        return Trajectory(self.timestamps[idx], self.T_world_cam[idx])

    @property
    def positions(self) -> np.ndarray:
        return self.T_world_cam[:, :3, 3]

    @property
    def quaternions_xyzw(self) -> np.ndarray:
        from scipy.spatial.transform import Rotation

        return Rotation.from_matrix(self.T_world_cam[:, :3, :3]).as_quat()

    def interpolate(self, timestamps: np.ndarray, max_gap: float | None = None) -> tuple[np.ndarray, "Trajectory"]:
        """Poses at ``timestamps`` (linear in translation, slerp in rotation) within the covered span.

        Returns (indices into ``timestamps`` that could be interpolated, the interpolated trajectory).
        With ``max_gap``, a query whose bracketing poses are further apart than ``max_gap`` seconds is
        dropped (interpolating across a ground-truth hole invents poses).
        """
        t_query = np.asarray(timestamps, dtype=np.float64).reshape(-1)
        if len(self) < 2:
            raise SequenceError("cannot interpolate a trajectory with fewer than 2 poses")
        inside = (t_query >= self.timestamps[0]) & (t_query <= self.timestamps[-1])
        keep = np.flatnonzero(inside)
        tq = t_query[keep]
        hi = np.clip(np.searchsorted(self.timestamps, tq, side="left"), 1, len(self) - 1)
        lo = hi - 1
        if max_gap is not None:
            ok = (self.timestamps[hi] - self.timestamps[lo]) <= max_gap
            # an exact hit needs no bracketing
            exact = np.isclose(self.timestamps[hi], tq, rtol=0, atol=1e-9) | np.isclose(
                self.timestamps[lo], tq, rtol=0, atol=1e-9
            )
            sel = ok | exact
            keep, tq, lo, hi = keep[sel], tq[sel], lo[sel], hi[sel]
        out = np.tile(np.eye(4), (len(tq), 1, 1))
        if len(tq):
            from scipy.spatial.transform import Rotation, Slerp

            slerp = Slerp(self.timestamps, Rotation.from_matrix(self.T_world_cam[:, :3, :3]))
            out[:, :3, :3] = slerp(tq).as_matrix()
            w = (tq - self.timestamps[lo]) / (self.timestamps[hi] - self.timestamps[lo])
            p = self.positions
            out[:, :3, 3] = (1 - w)[:, None] * p[lo] + w[:, None] * p[hi]
        return keep, Trajectory(tq, out)


# A file's quaternions are unit up to the rounding of their digits (4 decimals: |q| - 1 ~ 1e-4);
# one further off than this is not a rotation that was written down but a broken file.
QUATERNION_NORM_TOL = 0.01


def poses_from_tum_rows(rows: np.ndarray, *, where: str | os.PathLike = "trajectory",
                        linenos: list[int] | None = None) -> np.ndarray:
    """(N, 7) ``tx ty tz qx qy qz qw`` -> (N, 4, 4) T_world_cam.

    A quaternion whose norm is off 1 by more than ``QUATERNION_NORM_TOL`` (zero included) is a
    ``SequenceError`` naming ``where`` and, with ``linenos``, the line."""
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, 7)
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    if len(rows):
        q = rows[:, 3:7]
        norms = np.linalg.norm(q, axis=1)
        bad = np.flatnonzero(~(np.abs(norms - 1.0) <= QUATERNION_NORM_TOL))
        if len(bad):
            k = bad[0]
            at = f"{where}:{linenos[k]}" if linenos is not None else f"{where} (pose {k})"
            what = "has zero norm" if norms[k] < 1e-6 else f"has norm {norms[k]:.4g}, not 1 (tolerance {QUATERNION_NORM_TOL:g})"
            more = f"; {len(bad)} such poses" if len(bad) > 1 else ""
            raise SequenceError(f"{at}: the quaternion (qx qy qz qw) {what}{more}")
        T[:, :3, :3] = quaternions_to_matrices(q / norms[:, None])
        T[:, :3, 3] = rows[:, :3]
    return T


def _numeric_lines(path: Path, ncols: tuple[int, ...]) -> tuple[list[int], np.ndarray]:
    """Parse whitespace/comma separated numeric lines, skipping blanks and '#' comments.

    Returns (1-based line numbers, values (N, ncols)). Every bad line is reported with its number.
    """
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise SequenceError(f"{path}: file not found") from None
    except UnicodeDecodeError:
        raise SequenceError(f"{path}: not a text file") from None
    linenos, rows, width = [], [], None
    for i, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.replace(",", " ").split()
        if width is None:
            if len(parts) not in ncols:
                # a header line such as "timestamp tx ty ..." is allowed before the data starts
                if not rows and not _is_number(parts[0]):
                    continue
                raise SequenceError(
                    f"{path}:{i}: expected {' or '.join(map(str, ncols))} columns, got {len(parts)}: {s[:80]!r}"
                )
            width = len(parts)
        if len(parts) != width:
            raise SequenceError(f"{path}:{i}: expected {width} columns, got {len(parts)}: {s[:80]!r}")
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            if not rows and not _is_number(parts[0]):
                width = None if not rows else width
                continue
            raise SequenceError(f"{path}:{i}: not a number in {s[:80]!r}") from None
        if not np.all(np.isfinite(vals)):
            raise SequenceError(f"{path}:{i}: non-finite value in {s[:80]!r}")
        linenos.append(i)
        rows.append(vals)
    if not rows:
        raise SequenceError(f"{path}: no poses found")
    return linenos, np.asarray(rows, dtype=np.float64)


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _check_increasing(path: Path, linenos: list[int], t: np.ndarray, allow_duplicates: bool = False) -> None:
    bad = np.flatnonzero(np.diff(t) < 0 if allow_duplicates else np.diff(t) <= 0)
    if len(bad):
        j = bad[0] + 1
        what = "a repeated timestamp" if t[j] == t[j - 1] else "an earlier timestamp"
        raise SequenceError(
            f"{path}:{linenos[j]}: timestamp {t[j]:.6f} is not after the previous one ({t[j - 1]:.6f} on line "
            f"{linenos[j - 1]}, {what}): timestamps must increase"
        )


def read_tum_trajectory(path: str | os.PathLike, *, allow_duplicate_stamps: bool = False) -> Trajectory:
    """Read a TUM trajectory file (``timestamp tx ty tz qx qy qz qw``).

    ``allow_duplicate_stamps`` accepts repeated (non-decreasing) stamps, as evo does: real TUM
    ground truth has them (fr2_desk: two poses at 1311868229.5760); evaluation keeps both poses.
    """
    path = Path(path)
    linenos, rows = _numeric_lines(path, (8,))
    _check_increasing(path, linenos, rows[:, 0], allow_duplicate_stamps)
    return Trajectory(rows[:, 0], poses_from_tum_rows(rows[:, 1:], where=path, linenos=linenos))


def read_kitti_trajectory(
    path: str | os.PathLike,
    times: str | os.PathLike | np.ndarray | None = None,
    *,
    allow_duplicate_stamps: bool = False,
) -> Trajectory:
    """Read a KITTI poses file (12 numbers a line); timestamps from ``times`` or the frame index.

    A 13-column variant with the timestamp first (``poses_NN_kitti_with_time.txt``) is accepted too.
    """
    path = Path(path)
    linenos, rows = _numeric_lines(path, (12, 13))
    if rows.shape[1] == 13:
        t, rows = rows[:, 0], rows[:, 1:]
    elif times is None:
        t = np.arange(len(rows), dtype=np.float64)
    elif isinstance(times, np.ndarray):
        t = np.asarray(times, dtype=np.float64).reshape(-1)
    else:
        _, tr = _numeric_lines(Path(times), (1,))
        t = tr[:, 0]
    if len(t) != len(rows):
        raise SequenceError(f"{path}: {len(rows)} poses but {len(t)} timestamps in {times}")
    _check_increasing(path, linenos, t, allow_duplicate_stamps)
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3, :4] = rows.reshape(-1, 3, 4)
    return Trajectory(t, T)


def read_trajectory(
    path: str | os.PathLike, times: str | os.PathLike | None = None, *, allow_duplicate_stamps: bool = False
) -> Trajectory:
    """Read a TUM (8 columns) or KITTI (12 columns, or 13 with a leading timestamp) trajectory."""
    path = Path(path)
    _, rows = _numeric_lines(path, (8, 12, 13))
    if rows.shape[1] == 8:
        return read_tum_trajectory(path, allow_duplicate_stamps=allow_duplicate_stamps)
    return read_kitti_trajectory(path, times, allow_duplicate_stamps=allow_duplicate_stamps)


def format_tum_line(timestamp: float, T_world_cam: np.ndarray) -> str:
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(T_world_cam)[:3, :3]).as_quat()
    t = np.asarray(T_world_cam)[:3, 3]
    return (
        f"{timestamp:.6f} {t[0]:.9f} {t[1]:.9f} {t[2]:.9f} "
        f"{q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}\n"
    )


def write_tum_trajectory(path: str | os.PathLike, traj: Trajectory, header: str | None = None) -> None:
    """Write a TUM trajectory atomically (a reader never sees a half-written file)."""
    path = Path(path)
    buf = io.StringIO()
    buf.write(f"# {header}\n" if header else "")
    buf.write("# timestamp tx ty tz qx qy qz qw\n")
    for t, T in zip(traj.timestamps, traj.T_world_cam):
        buf.write(format_tum_line(t, T))
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(buf.getvalue())
    os.replace(tmp, path)


class TumTrajectoryWriter:
    """Appends poses line by line, so an interrupted run leaves a valid prefix.

    ``flush_interval_s``: a line reaches the file at most this long after it was written (0: each
    line is flushed at once). A flush is a system call that cost ~1 ms per frame on the project's
    VM; what is buffered is flushed by ``close`` (which every exit
    of the VO loop, Ctrl-C included, reaches) and lost only if the process is killed outright."""

    def __init__(self, path: str | os.PathLike, header: str | None = None, flush_interval_s: float = 0.0):
        if not flush_interval_s >= 0:
            raise ValueError(f"TumTrajectoryWriter: flush_interval_s must be >= 0, got {flush_interval_s!r}")
        self.path = Path(path)
        self.flush_interval_s = float(flush_interval_s)
        self._f = open(self.path, "w")
        if header:
            self._f.write(f"# {header}\n")
        self._f.write("# timestamp tx ty tz qx qy qz qw\n")
        self.flush()

    def write(self, timestamp: float, T_world_cam: np.ndarray) -> None:
        self._f.write(format_tum_line(timestamp, T_world_cam))
        if time.monotonic() - self._flushed_at >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Everything written so far into the file (readers see it)."""
        self._f.flush()
        self._flushed_at = time.monotonic()

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def associate_timestamps(t_a: np.ndarray, t_b: np.ndarray, max_diff: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """TUM ``associate.py`` matching: pairs within ``max_diff``, closest first, each used at most once.

    Returns index arrays (ia, ib), sorted by ia.
    """
    t_a = np.asarray(t_a, dtype=np.float64)
    t_b = np.asarray(t_b, dtype=np.float64)
    if len(t_a) == 0 or len(t_b) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    # candidate pairs: for sorted t_b, only neighbours within max_diff matter
    order_b = np.argsort(t_b, kind="stable")
    tb_sorted = t_b[order_b]
    lo = np.searchsorted(tb_sorted, t_a - max_diff, side="left")
    hi = np.searchsorted(tb_sorted, t_a + max_diff, side="right")
    counts = hi - lo
    ia = np.repeat(np.arange(len(t_a)), counts)
    offs = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    jb = order_b[np.repeat(lo, counts) + offs]
    diff = np.abs(t_a[ia] - t_b[jb])
    ok = diff < max_diff
    ia, jb, diff = ia[ok], jb[ok], diff[ok]
    order = np.lexsort((jb, ia, diff))  # closest first, ties broken by index
    used_a = np.zeros(len(t_a), bool)
    used_b = np.zeros(len(t_b), bool)
    out_a, out_b = [], []
    for k in order:  # loop over candidate pairs (a few per frame), not pixels
        a, b = ia[k], jb[k]
        if not used_a[a] and not used_b[b]:
            used_a[a] = used_b[b] = True
            out_a.append(a)
            out_b.append(b)
    out_a = np.asarray(out_a, dtype=int)
    out_b = np.asarray(out_b, dtype=int)
    s = np.argsort(out_a, kind="stable")
    return out_a[s], out_b[s]
