"""Trajectory metrics: timestamp association, Umeyama alignment, ATE and RPE.

The numbers equal evo 1.38's (the reference implementation, GPL, not imported here) under the
same settings; tests compare them on real trajectories. Semantics, as evo's:

- Association (``associate``): the trajectory with fewer poses (the estimate when both have as
  many) is searched in the other for the nearest stamp within ``max_diff``; each of its poses is
  used at most once, a pose of the longer one can be matched twice. ``offset`` is added to the
  estimate's stamps.
- Alignment: Umeyama on the matched positions, estimate onto ground truth. Sim(3) scales the
  estimate's translations first, then applies (R, t): p -> s R p + t, rotations R R_est.
- ATE: |p_est_aligned - p_gt| per matched pose (evo's APE, translation part).
- RPE: for pose pairs (i, j), E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j) (Q ground truth, P the *aligned*
  estimate, as ``evo_rpe -a/-as``; only Sim(3) changes it), translation |t(E)| and rotation angle
  of R(E) in degrees. Pairs in frames: (0, d), (d, 2d), ... (evo's ``all_pairs=False``) or every
  (i, i+d) with ``all_pairs``. Pairs in seconds (evo has no such unit): TUM ``evaluate_rpe.py``'s
  fixed-delta pairs, every i with the j whose stamp is nearest t_i + delta, kept when that stamp is
  within ``rel_tol * delta`` of it (TUM drops only the pairs ending on the last pose instead).

Default association window: ``DEFAULT_MAX_DIFF`` = 0.02 s, the TUM convention the project uses
for RGB-D association (evo's own default is 0.01 s); every report states the window used.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from sequences.alignment import sim3_matrix, umeyama_alignment
from sequences.errors import SequenceError
from sequences.trajectory import Trajectory, read_trajectory, rotation_angles

AlignMode = Literal["none", "se3", "sim3"]
RpeUnit = Literal["frames", "seconds"]
Association = Literal["time", "index"]

ALIGN_MODES: tuple[str, ...] = ("none", "se3", "sim3")
RPE_UNITS: tuple[str, ...] = ("frames", "seconds")
ASSOCIATIONS: tuple[str, ...] = ("time", "index")

# One source of defaults for the library, EvaluationConfig and `scvo eval`.
DEFAULT_ALIGN: AlignMode = "se3"
DEFAULT_MAX_DIFF = 0.02  # seconds; TUM convention (evo's default is 0.01)
DEFAULT_OFFSET = 0.0
DEFAULT_RPE_DELTA = 1.0
DEFAULT_RPE_UNIT: RpeUnit = "frames"
DEFAULT_RPE_REL_TOL = 0.1  # seconds unit: accepted |t_j - t_i - delta| as a fraction of delta
MIN_POSES_TO_ALIGN = 3


@dataclass
class EvaluationConfig:
    """Settings of ``evaluate_trajectory`` (e.g. embedded in a VO run's config)."""

    align: AlignMode = DEFAULT_ALIGN
    max_diff: float = DEFAULT_MAX_DIFF
    offset: float = DEFAULT_OFFSET
    association: Association = "time"
    rpe_delta: float = DEFAULT_RPE_DELTA
    rpe_unit: RpeUnit = DEFAULT_RPE_UNIT
    rpe_all_pairs: bool | None = None  # None: False for frames (evo), True for seconds (TUM)
    rpe_rel_tol: float = DEFAULT_RPE_REL_TOL


@dataclass(frozen=True)
class ErrorStats:
    """evo's statistics of an error array (std is the population std, as numpy's default)."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    sse: float

    @classmethod
    def of(cls, errors: np.ndarray) -> "ErrorStats":
        e = np.asarray(errors, dtype=np.float64)
        if e.size == 0:
            raise ValueError("no errors to summarise")
        sq = e * e
        return cls(
            rmse=math.sqrt(float(np.mean(sq))),
            mean=float(np.mean(e)),
            median=float(np.median(e)),
            std=float(np.std(e)),
            min=float(np.min(e)),
            max=float(np.max(e)),
            sse=float(np.sum(sq)),
        )


@dataclass(frozen=True)
class Alignment:
    """The similarity applied to the estimate: p -> scale * R p + t."""

    mode: AlignMode
    R: np.ndarray  # (3, 3)
    t: np.ndarray  # (3,)
    scale: float

    @property
    def matrix(self) -> np.ndarray:
        """4x4 [[scale R, t], [0, 1]] (evo's ``alignment_transformation_sim3``)."""
        return sim3_matrix(self.R, self.t, self.scale)

    @classmethod
    def identity(cls) -> "Alignment":
        return cls("none", np.eye(3), np.zeros(3), 1.0)


@dataclass
class RpeResult:
    pairs: np.ndarray  # (K, 2) int indices (i, j) into the matched trajectories
    trans_errors: np.ndarray  # (K,) metres (estimate units for unaligned monocular)
    rot_errors_deg: np.ndarray  # (K,) degrees

    @property
    def trans(self) -> ErrorStats:
        return ErrorStats.of(self.trans_errors)

    @property
    def rot_deg(self) -> ErrorStats:
        return ErrorStats.of(self.rot_errors_deg)


@dataclass
class TrajectoryMetrics:
    """Everything ``evaluate_trajectory`` found; ``to_dict()`` is the ``scvo eval --json`` object."""

    ate: ErrorStats
    rpe_trans: ErrorStats
    rpe_rot_deg: ErrorStats
    matched: int
    est_poses: int
    gt_poses: int
    alignment: Alignment
    max_diff: float
    offset: float
    association: Association
    rpe_delta: float
    rpe_unit: RpeUnit
    rpe_all_pairs: bool
    # per-pose arrays (for plots and further analysis), all over the matched poses
    timestamps: np.ndarray = field(repr=False)  # (N,) estimate stamps of the matched poses
    idx_est: np.ndarray = field(repr=False)  # (N,) indices into the input estimate
    idx_gt: np.ndarray = field(repr=False)  # (N,) indices into the input ground truth
    est_aligned: Trajectory = field(repr=False)  # matched estimate after alignment
    gt_matched: Trajectory = field(repr=False)  # matched ground truth
    ate_errors: np.ndarray = field(repr=False)  # (N,) metres
    rpe_pairs: np.ndarray = field(repr=False)  # (K, 2) indices into the matched poses
    rpe_trans_errors: np.ndarray = field(repr=False)  # (K,)
    rpe_rot_errors_deg: np.ndarray = field(repr=False)  # (K,)
    est_name: str = "estimate"
    gt_name: str = "ground truth"

    @property
    def align(self) -> AlignMode:
        return self.alignment.mode

    @property
    def scale(self) -> float:
        return self.alignment.scale

    def to_dict(self) -> dict:
        """JSON-able: ``ate`` {rmse, mean, median, max, std, min}, ``rpe`` {trans_*, rot_*_deg, pairs},
        ``matched``, ``align``, ``scale`` (1.0 unless sim3) and the settings that produced them."""
        a, rt, rr = self.ate, self.rpe_trans, self.rpe_rot_deg
        rpe_delta = int(self.rpe_delta) if self.rpe_unit == "frames" else float(self.rpe_delta)
        return {
            "ate": {"rmse": a.rmse, "mean": a.mean, "median": a.median, "max": a.max, "std": a.std, "min": a.min},
            "rpe": {
                "trans_rmse": rt.rmse,
                "trans_mean": rt.mean,
                "trans_median": rt.median,
                "trans_max": rt.max,
                "rot_rmse_deg": rr.rmse,
                "rot_mean_deg": rr.mean,
                "rot_median_deg": rr.median,
                "rot_max_deg": rr.max,
                "pairs": int(len(self.rpe_pairs)),
            },
            "matched": int(self.matched),
            "est_poses": int(self.est_poses),
            "gt_poses": int(self.gt_poses),
            "align": self.align,
            "scale": float(self.scale),
            "alignment_sim3": self.alignment.matrix.tolist(),
            "association": self.association,
            "max_diff": float(self.max_diff),
            "offset": float(self.offset),
            "rpe_delta": rpe_delta,
            "rpe_unit": self.rpe_unit,
            "rpe_all_pairs": bool(self.rpe_all_pairs),
            "est": self.est_name,
            "gt": self.gt_name,
        }

    def format_table(self) -> str:
        """A readable multi-line report (what ``scvo eval`` prints)."""
        if self.association == "time":
            assoc = f"by timestamp, max_diff {self.max_diff:g} s, offset {self.offset:g} s"
        else:
            assoc = "by index (pose i with pose i)"
        align = {"none": "none", "se3": "SE(3) Umeyama", "sim3": "Sim(3) Umeyama"}[self.align]
        delta = f"{int(self.rpe_delta)} frames" if self.rpe_unit == "frames" else f"{self.rpe_delta:g} s"
        pairs = "all pairs" if self.rpe_all_pairs else "consecutive pairs"
        rows = [
            ("ATE [m]", self.ate),
            ("RPE trans [m]", self.rpe_trans),
            ("RPE rot [deg]", self.rpe_rot_deg),
        ]
        head = f"{'':<15}{'rmse':>12}{'mean':>12}{'median':>12}{'max':>12}{'std':>12}{'min':>12}"
        lines = [
            f"estimate      {self.est_name}",
            f"ground truth  {self.gt_name}",
            f"matched       {self.matched} poses (of {self.est_poses} estimated, {self.gt_poses} ground truth), {assoc}",
            f"alignment     {align}, scale {self.scale:.6f}",
            f"RPE           delta {delta}, {pairs}: {len(self.rpe_pairs)} pairs",
            "",
            head,
        ]
        for name, st in rows:
            lines.append(
                f"{name:<15}{st.rmse:>12.6f}{st.mean:>12.6f}{st.median:>12.6f}{st.max:>12.6f}{st.std:>12.6f}{st.min:>12.6f}"
            )
        return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# association


def _match_nearest(stamps_short: np.ndarray, stamps_long: np.ndarray, max_diff: float) -> tuple[np.ndarray, np.ndarray]:
    """evo ``sync.matching_time_indices`` (binary-search branch), vectorised.

    For each stamp of ``stamps_short`` inside the span of ``stamps_long`` +- max_diff: the nearer of
    its two neighbours in ``stamps_long`` (the upper one only when strictly nearer), if within
    ``max_diff``.
    """
    if np.any(np.diff(stamps_long) < 0):
        raise SequenceError("timestamps must be sorted to associate trajectories")
    inside = (stamps_short >= stamps_long[0] - max_diff) & (stamps_short <= stamps_long[-1] + max_diff)
    i_short = np.flatnonzero(inside)
    s = stamps_short[i_short]
    upper = np.minimum(np.searchsorted(stamps_long, s, side="right"), len(stamps_long) - 1)
    diff_ub = stamps_long[upper] - s
    diff_lb = np.where(upper > 0, s - stamps_long[np.maximum(upper - 1, 0)], np.inf)
    take_ub = (diff_ub <= max_diff) & (diff_ub < diff_lb)
    take_lb = ~take_ub & (diff_lb <= max_diff) & (diff_lb <= diff_ub)
    best = np.where(take_ub, upper, upper - 1)
    ok = take_ub | take_lb
    return i_short[ok], best[ok]


def associate(
    est: Trajectory, gt: Trajectory, max_diff: float = DEFAULT_MAX_DIFF, offset: float = DEFAULT_OFFSET
) -> tuple[np.ndarray, np.ndarray]:
    """Indices (idx_est, idx_gt) of matched poses, sorted by time (evo's association, see module doc).

    ``offset`` (seconds) is added to the estimate's stamps before matching. May return empty arrays;
    ``evaluate_trajectory`` turns that into an error naming both time ranges.
    """
    if not (max_diff >= 0 and math.isfinite(max_diff)):
        raise ValueError(f"max_diff must be a non-negative number of seconds, got {max_diff!r}")
    if len(est) == 0 or len(gt) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    # evo: traj_1 = ground truth, traj_2 = estimate (offset applies to it); the shorter is searched,
    # the estimate when both are as long.
    if len(est) > len(gt):
        i_gt, i_est = _match_nearest(gt.timestamps, est.timestamps + offset, max_diff)
    else:
        i_est, i_gt = _match_nearest(est.timestamps, gt.timestamps + (-offset), max_diff)
    return i_est.astype(int), i_gt.astype(int)


# --------------------------------------------------------------------------------------------
# alignment and errors


def _check_align_mode(mode: str) -> None:
    if mode not in ALIGN_MODES:
        raise ValueError(f"unknown alignment {mode!r}: expected one of {', '.join(ALIGN_MODES)}")


def align_trajectory(est: Trajectory, gt: Trajectory, mode: AlignMode = DEFAULT_ALIGN) -> tuple[Trajectory, Alignment]:
    """Align matched ``est`` onto matched ``gt`` (same length, pose i of one matched to pose i of the
    other). Returns (aligned estimate, the Alignment applied)."""
    _check_align_mode(mode)
    if len(est) != len(gt):
        raise ValueError(f"align_trajectory needs matched trajectories, got {len(est)} and {len(gt)} poses")
    if mode == "none":
        return Trajectory(est.timestamps.copy(), est.T_world_cam.copy()), Alignment.identity()
    if len(est) < MIN_POSES_TO_ALIGN:
        raise SequenceError(
            f"only {len(est)} matched poses: {mode} alignment needs at least {MIN_POSES_TO_ALIGN} "
            "(use --align none, or a larger --max-diff)"
        )
    R, t, s = umeyama_alignment(est.positions.T, gt.positions.T, with_scale=(mode == "sim3"))
    T = est.T_world_cam.copy()
    T[:, :3, :3] = R @ est.T_world_cam[:, :3, :3]
    T[:, :3, 3] = (s * est.positions) @ R.T + t
    return Trajectory(est.timestamps.copy(), T), Alignment(mode, R, t, s)


def ate(est_aligned: Trajectory, gt: Trajectory) -> np.ndarray:
    """Per-pose absolute trajectory error (m): |p_est - p_gt| of matched, aligned trajectories."""
    if len(est_aligned) != len(gt):
        raise ValueError(f"ate needs matched trajectories, got {len(est_aligned)} and {len(gt)} poses")
    return np.linalg.norm(est_aligned.positions - gt.positions, axis=1)


def _check_delta(delta: float, unit: str) -> None:
    if unit not in RPE_UNITS:
        raise ValueError(f"unknown RPE unit {unit!r}: expected one of {', '.join(RPE_UNITS)}")
    if not (math.isfinite(delta) and delta > 0):
        raise ValueError(f"RPE delta must be positive, got {delta!r}")
    if unit == "frames" and float(delta) != int(delta):
        raise ValueError(f"RPE delta in frames must be a whole number, got {delta!r}")


def rpe_pairs(
    timestamps: np.ndarray,
    delta: float = DEFAULT_RPE_DELTA,
    unit: RpeUnit = DEFAULT_RPE_UNIT,
    all_pairs: bool | None = None,
    rel_tol: float = DEFAULT_RPE_REL_TOL,
) -> np.ndarray:
    """(K, 2) index pairs (i, j) for RPE over ``delta`` frames or seconds (see module doc).

    ``all_pairs`` None picks each reference's choice: consecutive pairs for frames (evo), every
    start pose for seconds (TUM). Raises if ``delta`` leaves no pair.
    """
    _check_delta(delta, unit)
    t = np.asarray(timestamps, dtype=np.float64).reshape(-1)
    n = len(t)
    if all_pairs is None:
        all_pairs = unit == "seconds"
    if unit == "frames":
        d = int(delta)
        if all_pairs:
            i = np.arange(max(n - d, 0))
            pairs = np.stack([i, i + d], axis=1)
        else:
            ids = np.arange(0, n, d)
            pairs = np.stack([ids[:-1], ids[1:]], axis=1)
        if len(pairs) == 0:
            raise SequenceError(f"RPE delta {d} frames leaves no pose pair: only {n} matched poses")
        return pairs.astype(int)
    if n < 2:
        raise SequenceError(f"RPE needs at least 2 matched poses, got {n}")
    tol = rel_tol * delta

    def partner(i: np.ndarray) -> np.ndarray:
        target = t[i] + delta
        hi = np.clip(np.searchsorted(t, target), 1, n - 1)
        lo = hi - 1
        return np.where(np.abs(t[hi] - target) < np.abs(t[lo] - target), hi, lo)

    if all_pairs:
        i = np.arange(n)
        j = partner(i)
        ok = (j > i) & (np.abs(t[j] - t[i] - delta) <= tol)
        pairs = np.stack([i[ok], j[ok]], axis=1)
    else:
        chain = []  # non-overlapping: each pair starts where the previous one ended
        i = 0
        while i < n - 1:
            j = int(partner(np.array([i]))[0])
            if j <= i or abs(t[j] - t[i] - delta) > tol:
                i += 1  # no partner within tolerance (a gap in time): try the next start
                continue
            chain.append((i, j))
            i = j
        pairs = np.asarray(chain, dtype=int).reshape(-1, 2)
    if len(pairs) == 0:
        span = t[-1] - t[0]
        raise SequenceError(
            f"RPE delta {delta:g} s leaves no pose pair within tolerance {tol:g} s "
            f"(matched poses span {span:g} s)"
        )
    return pairs.astype(int)


def _inverse_se3(T: np.ndarray) -> np.ndarray:
    # R^T, -R^T t (as evo's se3_inverse: exact for rotations, and the same numbers for KITTI's
    # slightly non-orthonormal ones)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out = np.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def rpe(
    est: Trajectory,
    gt: Trajectory,
    delta: float = DEFAULT_RPE_DELTA,
    unit: RpeUnit = DEFAULT_RPE_UNIT,
    all_pairs: bool | None = None,
    rel_tol: float = DEFAULT_RPE_REL_TOL,
) -> RpeResult:
    """Relative pose error of matched trajectories over ``delta`` frames or seconds of ``est``'s stamps."""
    if len(est) != len(gt):
        raise ValueError(f"rpe needs matched trajectories, got {len(est)} and {len(gt)} poses")
    pairs = rpe_pairs(est.timestamps, delta, unit, all_pairs, rel_tol)
    i, j = pairs[:, 0], pairs[:, 1]
    Q, P = gt.T_world_cam, est.T_world_cam
    Q_rel = _inverse_se3(Q[i]) @ Q[j]
    P_rel = _inverse_se3(P[i]) @ P[j]
    E = _inverse_se3(Q_rel) @ P_rel
    trans = np.linalg.norm(E[:, :3, 3], axis=1)
    rot = np.rad2deg(rotation_angles(E[:, :3, :3]))
    return RpeResult(pairs, trans, rot)


# --------------------------------------------------------------------------------------------
# the entry point


def _time_range(t: np.ndarray) -> str:
    return f"{t[0]:.6f}..{t[-1]:.6f} s" if len(t) else "empty"


def evaluate_trajectory(
    est: Trajectory,
    gt: Trajectory,
    *,
    align: AlignMode = DEFAULT_ALIGN,
    max_diff: float = DEFAULT_MAX_DIFF,
    offset: float = DEFAULT_OFFSET,
    association: Association = "time",
    rpe_delta: float = DEFAULT_RPE_DELTA,
    rpe_unit: RpeUnit = DEFAULT_RPE_UNIT,
    rpe_all_pairs: bool | None = None,
    rpe_rel_tol: float = DEFAULT_RPE_REL_TOL,
    est_name: str = "estimate",
    gt_name: str = "ground truth",
) -> TrajectoryMetrics:
    """Associate, align, and compute ATE and RPE of ``est`` against ``gt`` (both T_world_cam).

    ``association="index"`` pairs pose i with pose i (KITTI files without timestamps; both must
    have as many poses), otherwise stamps are matched within ``max_diff`` seconds after adding
    ``offset`` to the estimate's. RPE is computed on the aligned estimate. ``EvaluationConfig``
    holds the same settings: ``evaluate_trajectory(est, gt, **dataclasses.asdict(cfg))``.
    """
    _check_align_mode(align)
    _check_delta(rpe_delta, rpe_unit)
    if association not in ASSOCIATIONS:
        raise ValueError(f"unknown association {association!r}: expected one of {', '.join(ASSOCIATIONS)}")
    if len(est) == 0 or len(gt) == 0:
        raise SequenceError(f"{est_name if len(est) == 0 else gt_name}: trajectory is empty")
    if association == "index":
        if len(est) != len(gt):
            raise SequenceError(
                f"cannot associate by index: {est_name} has {len(est)} poses, {gt_name} has {len(gt)} "
                "(give timestamps for both to associate by time)"
            )
        idx_est = idx_gt = np.arange(len(est))
    else:
        idx_est, idx_gt = associate(est, gt, max_diff, offset)
        if len(idx_est) == 0:
            raise SequenceError(
                f"no poses match within max_diff {max_diff:g} s: {est_name} covers "
                f"{_time_range(est.timestamps)}, {gt_name} covers {_time_range(gt.timestamps)}"
                + (f" (offset {offset:g} s added to the estimate)" if offset else "")
            )
    est_m, gt_m = est[idx_est], gt[idx_gt]
    est_aligned, alignment = align_trajectory(est_m, gt_m, align)
    ate_errors = ate(est_aligned, gt_m)
    if rpe_all_pairs is None:
        rpe_all_pairs = rpe_unit == "seconds"
    rel = rpe(est_aligned, gt_m, rpe_delta, rpe_unit, rpe_all_pairs, rpe_rel_tol)
    return TrajectoryMetrics(
        ate=ErrorStats.of(ate_errors),
        rpe_trans=rel.trans,
        rpe_rot_deg=rel.rot_deg,
        matched=len(idx_est),
        est_poses=len(est),
        gt_poses=len(gt),
        alignment=alignment,
        max_diff=float(max_diff),
        offset=float(offset),
        association=association,
        rpe_delta=float(rpe_delta),
        rpe_unit=rpe_unit,
        rpe_all_pairs=bool(rpe_all_pairs),
        timestamps=est_m.timestamps,
        idx_est=idx_est,
        idx_gt=idx_gt,
        est_aligned=est_aligned,
        gt_matched=gt_m,
        ate_errors=ate_errors,
        rpe_pairs=rel.pairs,
        rpe_trans_errors=rel.trans_errors,
        rpe_rot_errors_deg=rel.rot_errors_deg,
        est_name=est_name,
        gt_name=gt_name,
    )


def evaluate_config(est: Trajectory, gt: Trajectory, config: EvaluationConfig, **names) -> TrajectoryMetrics:
    """``evaluate_trajectory`` with the settings of an ``EvaluationConfig``."""
    return evaluate_trajectory(est, gt, **dataclasses.asdict(config), **names)


# --------------------------------------------------------------------------------------------
# reading an evaluation pair from files


def _first_row_columns(path: Path) -> int:
    """Columns of the first data line (blank, '#' and a non-numeric header line skipped)."""
    try:
        with open(path) as f:
            for line in f:
                parts = line.strip().replace(",", " ").split()
                if not parts or parts[0].startswith("#"):
                    continue
                try:
                    float(parts[0])
                except ValueError:
                    continue
                return len(parts)
    except FileNotFoundError:
        raise SequenceError(f"{path}: file not found") from None
    except UnicodeDecodeError:
        raise SequenceError(f"{path}: not a text file") from None
    raise SequenceError(f"{path}: no poses found")


def read_trajectory_pair(
    est_path: str | os.PathLike,
    gt_path: str | os.PathLike,
    *,
    est_times: str | os.PathLike | None = None,
    gt_times: str | os.PathLike | None = None,
) -> tuple[Trajectory, Trajectory, Association, bool]:
    """Read an estimate and its ground truth (TUM or KITTI) and decide how to associate them.

    Returns (est, gt, association, has_timestamps). Files with timestamps (TUM, 13-column KITTI,
    or KITTI with a times file) are associated by time. When neither has timestamps (plain KITTI,
    as ``evo_ape kitti``) poses are paired by index; when only one has them and both have as many
    poses, they are paired by index and the other borrows those stamps.
    """
    est_path, gt_path = Path(est_path), Path(gt_path)
    est_timed = est_times is not None or _first_row_columns(est_path) in (8, 13)
    gt_timed = gt_times is not None or _first_row_columns(gt_path) in (8, 13)
    # repeated stamps are kept in ground truth, as evo keeps them (real TUM ground truth has some);
    # an estimate with two poses at one time is a broken file (file:line in the error)
    est = read_trajectory(est_path, est_times)
    gt = read_trajectory(gt_path, gt_times, allow_duplicate_stamps=True)
    if est_timed and gt_timed:
        return est, gt, "time", True
    if len(est) != len(gt):
        untimed = est_path if not est_timed else gt_path
        flag = "--est-times" if not est_timed else "--gt-times"
        raise SequenceError(
            f"{untimed}: no timestamps (KITTI format) and the trajectories differ in length "
            f"({len(est)} estimated vs {len(gt)} ground-truth poses), so poses cannot be paired by index; "
            f"give its times file ({flag})"
        )
    if est_timed:
        gt = Trajectory(est.timestamps.copy(), gt.T_world_cam)
    elif gt_timed:
        est = Trajectory(gt.timestamps.copy(), est.T_world_cam)
    return est, gt, "index", est_timed or gt_timed
