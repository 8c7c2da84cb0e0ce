"""sequence.yaml: every key parsed and validated; unknown keys and bad values name the file."""

import numpy as np
import pytest

from sequences.descriptor import read_descriptor
from sequences.errors import SequenceError


def _write(tmp_path, text):
    p = tmp_path / "sequence.yaml"
    p.write_text(text)
    return p


def test_all_keys(tmp_path):
    p = _write(
        tmp_path,
        """
format: tum
name: office
rgb: rgb.txt
depth: depth.txt
groundtruth: gt.txt
masks: mask.txt
times: times.txt
depth_scale: 1000
depth_invalid: [65535]
K: [525, 526, 319.5, 239.5]
distortion: [0.1, -0.2, 0.0, 0.0, 0.05]
depth_K: [[585, 0, 320], [0, 585, 240], [0, 0, 1]]
T_rgb_depth: [[1, 0, 0, 0.025], [0, 1, 0, 0], [0, 0, 1, 0]]
fps: 15
synthetic: true
""",
    )
    d = read_descriptor(p)
    assert d.format == "tum" and d.name == "office" and d.masks == "mask.txt" and d.times == "times.txt"
    assert d.depth_scale == 1000.0 and d.depth_invalid == (65535.0,) and d.fps == 15.0 and d.synthetic
    np.testing.assert_allclose(d.K, [[525, 0, 319.5], [0, 526, 239.5], [0, 0, 1]])
    np.testing.assert_allclose(d.depth_K[0], [585, 0, 320])
    assert d.T_rgb_depth.shape == (4, 4) and d.T_rgb_depth[0, 3] == 0.025
    assert d.distortion.shape == (5,)
    assert d.has("depth") and not d.has("nothing")


def test_synth_generator_keys_are_accepted(tmp_path):
    # what `scvo synth` writes (sequences/synth brief)
    p = _write(tmp_path, "format: tum\ndepth_scale: 5000\nmasks: mask.txt\nK: [[200, 0, 159.5], [0, 200, 119.5], [0, 0, 1]]\nfps: 30\nsynthetic: true\n")
    d = read_descriptor(p)
    assert d.depth_scale == 5000 and d.masks == "mask.txt"


def test_empty_file_is_fine(tmp_path):
    d = read_descriptor(_write(tmp_path, "# nothing\n"))
    assert d.format is None and d.K is None


@pytest.mark.parametrize(
    "text, needle",
    [
        ("depth_sacle: 1000\n", "unknown key 'depth_sacle'"),
        ("format: rosbag\n", "format: expected one of tum, kitti, folder, video"),
        ("depth_scale: -5\n", "depth_scale: expected a positive number"),
        ("depth_scale: yes\n", "depth_scale: expected a positive number"),
        ("K: [1, 2, 3]\n", "K: expected a 3x3 matrix"),
        ("T_rgb_depth: [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]\n", "T_rgb_depth: not a rigid transform"),
        ("distortion: [1, 2]\n", "distortion: expected 4, 5"),
        ("rgb: 5\n", "rgb: expected a file or folder name"),
        ("- a\n- b\n", "expected a mapping"),
        ("synthetic: maybe\n", "synthetic: expected true or false"),
        ("depth_invalid: [a]\n", "depth_invalid"),
    ],
)
def test_bad_values_name_file_and_key(tmp_path, text, needle):
    p = _write(tmp_path, text)
    with pytest.raises(SequenceError) as exc:
        read_descriptor(p)
    assert str(p) in str(exc.value) and needle in str(exc.value)


def test_yaml_syntax_error_names_the_line(tmp_path):
    p = _write(tmp_path, "format: tum\nK: [1, 2\nfps: 3\n")
    with pytest.raises(SequenceError, match=r"sequence.yaml:\d+: invalid YAML"):
        read_descriptor(p)
