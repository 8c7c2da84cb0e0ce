"""Figures of a trajectory evaluation: top view, x/y/z over time, ATE over time (one PNG).

matplotlib (Agg backend, headless) is imported inside the functions: importing this module is
cheap. ``plot_trajectory_evaluation`` takes a ``TrajectoryMetrics`` (``scvo eval``, the VO loop's
metrics) or plain arrays via ``plot_trajectories`` (e.g. a VO run without ground truth).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

AXIS_NAMES = ("x", "y", "z")
EST_COLOR = "tab:blue"
GT_COLOR = "0.25"


def top_view_axes(positions: np.ndarray) -> tuple[int, int]:
    """The two axes (indices, ascending) along which ``positions`` (N, 3) extend most: the plane a
    "view from above" shows (x-z for an OpenCV camera moving on the floor, x-y for TUM's mocap)."""
    extent = np.ptp(np.asarray(positions, dtype=np.float64).reshape(-1, 3), axis=0)
    a, b = np.sort(np.argsort(-extent, kind="stable")[:2])
    return int(a), int(b)


def plot_trajectories(
    out_png: str | os.PathLike,
    timestamps: np.ndarray,
    est_positions: np.ndarray,
    gt_positions: np.ndarray | None = None,
    ate_errors: np.ndarray | None = None,
    *,
    title: str = "",
    est_label: str = "estimate",
    gt_label: str = "ground truth",
    time_label: str = "time [s]",
    ate_rmse: float | None = None,
    dpi: int = 110,
    unit: str = "m",
) -> Path:
    """Write the evaluation figure for (N, 3) positions at (N,) stamps; returns the path.

    ``unit`` labels the axes: "m" for metric poses, e.g. "network units" for a monocular run
    that no ground truth has scaled.

    Left: the top view (the plane of largest extent, equal aspect, start marked) and, when given,
    the per-pose ATE over time. Right: x, y, z over time. Ground truth and errors are optional.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.gridspec import GridSpec

    out_png = Path(out_png)
    t = np.asarray(timestamps, dtype=np.float64).reshape(-1)
    est = np.asarray(est_positions, dtype=np.float64).reshape(-1, 3)
    gt = None if gt_positions is None else np.asarray(gt_positions, dtype=np.float64).reshape(-1, 3)
    if len(t) != len(est) or (gt is not None and len(gt) != len(est)):
        raise ValueError(
            f"plot_trajectories: {len(t)} stamps, {len(est)} estimated and "
            f"{'no' if gt is None else len(gt)} ground-truth positions; expected as many of each"
        )
    if len(t) == 0:
        raise ValueError("plot_trajectories: nothing to plot (no poses)")
    t_rel = t - t[0]

    fig = plt.figure(figsize=(14, 8.5), dpi=dpi, layout="constrained")
    gs = GridSpec(3, 2, figure=fig, width_ratios=(1.15, 1.0))
    has_err = ate_errors is not None
    ax_top = fig.add_subplot(gs[0:2, 0] if has_err else gs[:, 0])
    a, b = top_view_axes(gt if gt is not None else est)
    if gt is not None:
        ax_top.plot(gt[:, a], gt[:, b], color=GT_COLOR, lw=1.6, ls="--", label=gt_label)
    ax_top.plot(est[:, a], est[:, b], color=EST_COLOR, lw=1.3, label=est_label)
    ax_top.plot(est[0, a], est[0, b], "o", color="tab:green", ms=7, label="start", zorder=5)
    ax_top.plot(est[-1, a], est[-1, b], "s", color="tab:red", ms=6, label="end", zorder=5)
    ax_top.set_xlabel(f"{AXIS_NAMES[a]} [{unit}]")
    ax_top.set_ylabel(f"{AXIS_NAMES[b]} [{unit}]")
    ax_top.set_aspect("equal", adjustable="datalim")
    ax_top.grid(True, alpha=0.3)
    ax_top.legend(loc="best", fontsize=9)
    ax_top.set_title(f"top view ({AXIS_NAMES[a]}-{AXIS_NAMES[b]} plane)", fontsize=10)

    if has_err:
        err = np.asarray(ate_errors, dtype=np.float64).reshape(-1)
        if len(err) != len(t):
            raise ValueError(f"plot_trajectories: {len(err)} ATE errors for {len(t)} poses")
        ax_err = fig.add_subplot(gs[2, 0])
        ax_err.plot(t_rel, err, color="tab:red", lw=1.0, label="ATE")
        rmse = float(np.sqrt(np.mean(err**2))) if ate_rmse is None else ate_rmse
        ax_err.axhline(rmse, color="k", lw=0.8, ls=":", label=f"RMSE {rmse:.4g} {unit}")
        ax_err.set_xlabel(time_label)
        ax_err.set_ylabel(f"ATE [{unit}]")
        ax_err.set_ylim(bottom=0)
        ax_err.grid(True, alpha=0.3)
        ax_err.legend(loc="upper left", fontsize=9)
        ax_err.set_title("absolute trajectory error over time", fontsize=10)

    for k in range(3):
        ax = fig.add_subplot(gs[k, 1])
        if gt is not None:
            ax.plot(t_rel, gt[:, k], color=GT_COLOR, lw=1.6, ls="--", label=gt_label)
        ax.plot(t_rel, est[:, k], color=EST_COLOR, lw=1.2, label=est_label)
        ax.set_ylabel(f"{AXIS_NAMES[k]} [{unit}]")
        ax.grid(True, alpha=0.3)
        if k == 0:
            ax.legend(loc="best", fontsize=9)
            ax.set_title("position over time", fontsize=10)
        if k == 2:
            ax.set_xlabel(time_label)
    if title:
        fig.suptitle(title, fontsize=11)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png)
    plt.close(fig)
    return out_png


def evaluation_title(metrics) -> str:
    """Two lines: what was compared, and ATE / RPE with the settings behind them."""
    align = {"none": "no alignment", "se3": "SE(3) Umeyama", "sim3": "Sim(3) Umeyama"}[metrics.align]
    scale = f", scale {metrics.scale:.4g}" if metrics.align == "sim3" else ""
    if metrics.association == "time":
        assoc = f"{metrics.matched} poses matched within {metrics.max_diff:g} s"
    else:
        assoc = f"{metrics.matched} poses paired by index"
    delta = f"{int(metrics.rpe_delta)} frames" if metrics.rpe_unit == "frames" else f"{metrics.rpe_delta:g} s"
    return (
        f"{Path(metrics.est_name).name} vs {Path(metrics.gt_name).name}: {assoc}\n"
        f"ATE RMSE {metrics.ate.rmse:.4g} m ({align}{scale})   "
        f"RPE/{delta}: {metrics.rpe_trans.rmse:.4g} m, {metrics.rpe_rot_deg.rmse:.4g} deg RMSE"
    )


def plot_trajectory_evaluation(metrics, out_png: str | os.PathLike, *, title: str | None = None,
                               time_label: str = "time [s]", dpi: int = 110) -> Path:
    """Write the figure of a ``TrajectoryMetrics`` (aligned estimate vs ground truth, ATE over
    time); the title gives ATE RMSE, the alignment, the association and the RPE."""
    return plot_trajectories(
        out_png,
        metrics.timestamps,
        metrics.est_aligned.positions,
        metrics.gt_matched.positions,
        metrics.ate_errors,
        title=evaluation_title(metrics) if title is None else title,
        est_label=f"estimate ({metrics.align}-aligned)" if metrics.align != "none" else "estimate",
        time_label=time_label,
        ate_rmse=metrics.ate.rmse,
        dpi=dpi,
    )
