"""Depth map files: 16-bit PNG scaling, invalid values, saturation, previews, atomic writes."""

import cv2
import numpy as np
import pytest

from depth.depth_io import (
    colorize_depth,
    default_png_scale,
    depth_to_png16,
    read_png16_depth,
    write_image_atomic,
)


def test_default_png_scale_never_saturates():
    assert default_png_scale(100.0) == 500
    assert default_png_scale(10.0) == 5000
    assert default_png_scale(65.0) == 1000
    for max_depth in (0.5, 13.0, 80.0, 100.0, 400.0, 6000.0):
        assert max_depth * default_png_scale(max_depth) <= 65535


def test_png16_round_trip_invalid_and_saturation(tmp_path):
    depth = np.array([[0.1, 1.2345, 100.0], [np.nan, -1.0, 200.0]], dtype=np.float32)
    png = depth_to_png16(depth, 500)
    assert png.dtype == np.uint16
    np.testing.assert_array_equal(png, [[50, 617, 50000], [0, 0, 65535]])
    path = tmp_path / "d.png"
    write_image_atomic(path, png)
    back = read_png16_depth(path, 500)
    np.testing.assert_allclose(back[0], [0.1, 1.234, 100.0], atol=1 / 1000)
    assert back[1, 0] == 0 and back[1, 1] == 0
    assert [p.name for p in tmp_path.iterdir()] == ["d.png"]  # no temporary left behind


def test_preview_is_bright_where_near():
    depth = np.tile(np.linspace(0.5, 10, 64, dtype=np.float32), (32, 1))
    bgr = colorize_depth(depth)
    assert bgr.shape == (32, 64, 3) and bgr.dtype == np.uint8
    gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(int)
    assert gray[:, 0].mean() > gray[:, -1].mean() + 100


def test_read_errors(tmp_path):
    with pytest.raises(OSError, match="cannot read"):
        read_png16_depth(tmp_path / "missing.png", 500)
    path = tmp_path / "rgb.png"
    cv2.imwrite(str(path), np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(ValueError, match="16-bit"):
        read_png16_depth(path, 500)
