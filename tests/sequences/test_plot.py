"""sequences.plot: the evaluation figure is written, readable (non-blank panels), picks the right
top-view plane, and rejects mismatched inputs."""

from __future__ import annotations

import numpy as np
import pytest

from sequences.evaluation import evaluate_trajectory, read_trajectory_pair
from sequences.plot import evaluation_title, plot_trajectories, plot_trajectory_evaluation, top_view_axes


def _read_png(path):
    import matplotlib.image as mpimg

    return mpimg.imread(path)


def test_top_view_axes_is_the_plane_of_largest_extent():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(100, 3)) * [5.0, 0.1, 3.0]  # a car: x-z plane (y is down)
    assert top_view_axes(p) == (0, 2)
    p = rng.normal(size=(100, 3)) * [0.1, 2.0, 3.0]
    assert top_view_axes(p) == (1, 2)
    p = rng.normal(size=(100, 3)) * [2.0, 3.0, 0.1]  # TUM mocap: x-y
    assert top_view_axes(p) == (0, 1)


def test_evaluation_figure_of_real_kitti_run(shared_data, tmp_path):
    d = shared_data / "trajectories"
    est, gt, association, _ = read_trajectory_pair(
        d / "KITTI_00_ORB.txt", d / "KITTI_00_gt.txt", gt_times=d / "KITTI_00_gt_times.txt"
    )
    m = evaluate_trajectory(est, gt, align="se3", association=association,
                            est_name=str(d / "KITTI_00_ORB.txt"), gt_name=str(d / "KITTI_00_gt.txt"))
    out = plot_trajectory_evaluation(m, tmp_path / "sub" / "eval.png")
    assert out.is_file() and out.stat().st_size > 20_000
    img = _read_png(out)
    h, w = img.shape[:2]
    assert (w, h) == (1540, 935)  # 14 x 8.5 in at 110 dpi
    # every panel has ink: the four quadrants are not blank
    for quad in (img[: h // 2, : w // 2], img[: h // 2, w // 2 :], img[h // 2 :, : w // 2], img[h // 2 :, w // 2 :]):
        assert quad[..., :3].std() > 0.05
    title = evaluation_title(m)
    assert "KITTI_00_ORB.txt vs KITTI_00_gt.txt" in title and "ATE RMSE 1.303 m (SE(3) Umeyama)" in title


def test_plot_without_ground_truth_and_bad_inputs(tmp_path):
    t = np.linspace(0, 10, 50)
    p = np.stack([np.cos(t), np.sin(t), 0.1 * t], axis=1)
    out = plot_trajectories(tmp_path / "vo.png", t, p, title="VO run, no ground truth")
    assert out.is_file()
    with pytest.raises(ValueError, match="49 stamps, 50 estimated"):
        plot_trajectories(tmp_path / "x.png", t[1:], p)
    with pytest.raises(ValueError, match="3 ATE errors for 50 poses"):
        plot_trajectories(tmp_path / "x.png", t, p, p, np.zeros(3))


def test_axes_carry_the_unit_given(tmp_path, monkeypatch):
    """A monocular run without ground truth labels its axes in network units, not metres."""
    import matplotlib.figure

    labels = []
    real_savefig = matplotlib.figure.Figure.savefig

    def savefig(fig, *args, **kwargs):
        labels.extend(ax.get_ylabel() for ax in fig.axes)
        labels.extend(ax.get_xlabel() for ax in fig.axes)
        return real_savefig(fig, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", savefig)
    t = np.linspace(0, 1, 10)
    p = np.stack([t, 2 * t, 0 * t], axis=1)
    plot_trajectories(tmp_path / "mono.png", t, p, unit="network units")
    assert any("[network units]" in s for s in labels)
    assert not any("[m]" in s for s in labels)
    labels.clear()
    plot_trajectories(tmp_path / "metric.png", t, p)
    assert any("[m]" in s for s in labels)
