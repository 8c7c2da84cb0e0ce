"""Precedence of intrinsics, distortion and depth units: options > sequence.yaml > folder/rules > guesses."""

import numpy as np

from sequences import open_sequence
from sequences.base import SequenceOptions
from sequences.camera import resolve_sensor
from sequences.descriptor import SequenceDescriptor
from sequences.intrinsics import K_from_params, SEVEN_SCENES, TUM_FR1

K_CAM = K_from_params(600, 601, 320, 240)


def _opts(**kw):
    o = SequenceOptions(**kw)
    o.validate()
    return o


def test_rule_then_cam_txt_then_descriptor_then_option():
    desc = SequenceDescriptor()
    s = resolve_sensor(_opts(), desc, TUM_FR1, [("cam.txt", None)], has_depth=True)
    assert s.K_source == "dataset rule: TUM fr1" and s.distortion is not None and s.depth_scale == 5000
    s = resolve_sensor(_opts(), desc, TUM_FR1, [("cam.txt", K_CAM)], has_depth=True)
    assert s.K_source == "cam.txt" and s.distortion is None  # the rule's distortion belongs to its K
    desc = SequenceDescriptor(K=K_from_params(610, 611, 320, 240), distortion=np.array([0.1, 0, 0, 0, 0]), depth_scale=1000.0)
    s = resolve_sensor(_opts(), desc, TUM_FR1, [("cam.txt", K_CAM)], has_depth=True)
    assert s.K[1, 1] == 611 and s.distortion[0] == 0.1 and s.depth_scale == 1000
    s = resolve_sensor(_opts(K=[620, 621, 320, 240], depth_scale=2000.0), desc, TUM_FR1, [("cam.txt", K_CAM)], has_depth=True)
    assert s.K[1, 1] == 621 and s.distortion is None and s.depth_scale == 2000 and s.depth_scale_source == "option depth_scale"
    s = resolve_sensor(_opts(), SequenceDescriptor(), None, [], has_depth=False)
    assert s.K is None and s.K_source == "guess"


def test_seven_scenes_rule_reinterprets_cam_txt_as_the_depth_camera():
    s = resolve_sensor(_opts(), SequenceDescriptor(), SEVEN_SCENES, [("cam.txt", K_from_params(585, 585, 320, 240))], has_depth=True)
    np.testing.assert_allclose(s.K, SEVEN_SCENES.K)
    np.testing.assert_allclose(s.depth_K, K_from_params(585, 585, 320, 240))
    assert "cam.txt" in s.depth_K_source and s.depth_scale == 1000 and s.depth_invalid == (65535.0,)
    np.testing.assert_allclose(s.T_rgb_depth, np.eye(4))
    # the images come from the RGB camera whether or not depth is read
    s = resolve_sensor(_opts(), SequenceDescriptor(), SEVEN_SCENES, [("cam.txt", K_from_params(585, 585, 320, 240))], has_depth=False)
    np.testing.assert_allclose(s.K, SEVEN_SCENES.K)
    assert s.depth_K is None


def test_explicit_K_on_7scenes_still_registers_depth(shared_data):
    root = shared_data / "7scenes_redkitchen_0-499"
    seq = open_sequence(root, K=[530, 530, 313, 239], end=1)
    d = seq.describe()
    assert d["K_source"] == "option K" and d["depth"] == "registered"
    assert d["registration"]["K_rgb"][0][0] == 530 and d["registration"]["depth_K"][0][0] == 585
