"""VOConfig: one pure ``resolve`` gives the configuration a run uses (mode settings on every key
the user did not set, never on one they did), one source of defaults, non-finite values refused."""

import dataclasses
import math

import pytest

from scvo_base.config import apply_overrides, config_from_dict, save_config
from sequences.evaluation import EvaluationConfig
from vo.config import (
    MONOCULAR_DEFAULTS,
    NETWORK_DESCRIPTOR_DEFAULTS,
    VOConfig,
    changed_keys,
    config_file_keys,
    load_vo_config,
    resolve,
)
from vo.fusion import FusionConfig
from vo.pose_graph import PoseGraphConfig


def value(cfg, key):
    for part in key.split("."):
        cfg = getattr(cfg, part)
    return cfg


def mono(cfg=None, **kw):
    return resolve(cfg or VOConfig(), has_sensor_depth=False, has_network=True, network_depth_range=(0.2, 50.0), **kw)


def test_sensor_mode_keeps_the_defaults():
    cfg = resolve(VOConfig(), has_sensor_depth=True)
    assert (cfg.depth, cfg.pose) == ("sensor", "align")
    assert changed_keys(cfg) == {"depth", "pose"}


def test_monocular_mode_applies_its_settings_and_the_checkpoint_depth_range():
    cfg = mono()
    assert (cfg.depth, cfg.pose) == ("net", "flow")
    for key, v in MONOCULAR_DEFAULTS.items():
        assert value(cfg, key) == v, key
    assert cfg.align.direct.min_depth == cfg.mask.min_depth == 0.2
    assert cfg.align.direct.max_depth == cfg.mask.max_depth == 50.0
    assert cfg.graph.use_sim3 and cfg.eval.align == "sim3" and cfg.tsdf.units == "median_depth"


def test_a_value_the_user_set_is_never_overridden():
    base = apply_overrides(VOConfig(), {"align.direct.max_geometric_median": 0.05, "graph.use_sim3": False})
    # told which keys were set (scvo run: --config file, options, --set) ...
    cfg = mono(base, user_set={"align.direct.max_geometric_median", "graph.use_sim3", "tsdf"})
    assert cfg.align.direct.max_geometric_median == 0.05 and cfg.graph.use_sim3 is False
    assert cfg.tsdf == FusionConfig()  # a whole section set
    assert cfg.mask.ddiff_threshold == MONOCULAR_DEFAULTS["mask.ddiff_threshold"]  # not set: the mode's
    # ... or not told (run_vo's API): keys that differ from the defaults count as set (a key set to
    # its default value, graph.use_sim3=False here, can only be seen through user_set)
    cfg = mono(base)
    assert cfg.align.direct.max_geometric_median == 0.05 and cfg.graph.use_sim3 is True


def test_resolve_is_idempotent_and_a_saved_config_runs_the_same(tmp_path):
    cfg = mono(apply_overrides(VOConfig(), {"net.checkpoint": "x.ckpt"}))
    assert mono(cfg) == cfg
    save_config(cfg, tmp_path / "config.yaml")
    again = load_vo_config(tmp_path / "config.yaml")
    assert again == cfg
    # every key of the file counts as set: a second resolve with another depth range changes nothing
    keys = config_file_keys(tmp_path / "config.yaml")
    assert "align.direct.max_depth" in keys and "tsdf.units" in keys
    assert resolve(again, has_sensor_depth=False, has_network=True, network_depth_range=(1.0, 2.0), user_set=keys) == cfg


def test_network_descriptor_threshold_is_a_mode_default():
    cfg = mono(apply_overrides(VOConfig(), {"descriptor.kind": "network"}))
    assert cfg.loops.similarity_threshold == NETWORK_DESCRIPTOR_DEFAULTS["loops.similarity_threshold"]
    assert resolve(VOConfig(), has_sensor_depth=True).loops.similarity_threshold != cfg.loops.similarity_threshold


def test_one_source_of_defaults():
    cfg = VOConfig()
    assert cfg.graph == PoseGraphConfig()  # the loop kernel's parameter is PoseGraphConfig's
    assert cfg.eval == EvaluationConfig()
    assert cfg.net.device == "auto"

    def fusion_configs(x, where="cfg"):
        for f in dataclasses.fields(x):
            v = getattr(x, f.name)
            if isinstance(v, FusionConfig):
                yield f"{where}.{f.name}"
            elif dataclasses.is_dataclass(v):
                yield from fusion_configs(v, f"{where}.{f.name}")

    assert list(fusion_configs(cfg)) == ["cfg.tsdf"]


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_values_are_refused_naming_the_key(bad):
    with pytest.raises(ValueError, match=r"max_rotation_deg"):
        apply_overrides(VOConfig(), {"keyframes.max_rotation_deg": bad})
    with pytest.raises(ValueError, match=r"align\.direct"):
        config_from_dict(VOConfig, {"align": {"direct": {"max_geometric_median": bad}}})


def test_yaml_nan_is_refused(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("tsdf:\n  voxel_size: .nan\n")
    with pytest.raises(ValueError, match=r"tsdf\.voxel_size must be a finite number"):
        load_vo_config(f)


def test_guessed_intrinsics_are_refused_by_the_library_too(tmp_path):
    """run_vo behaves as scvo run: a sequence without intrinsics is refused unless accepted."""
    import cv2
    import numpy as np

    from vo.run_loop import open_for_vo, run_vo

    folder = tmp_path / "images"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"{i:04d}.png"), np.full((96, 128, 3), 100, np.uint8))
    with pytest.raises(ValueError, match="no intrinsics"):
        run_vo(folder, VOConfig(size=(128, 96)), tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()
    seq = open_for_vo(folder, VOConfig(size=(128, 96), accept_guessed_intrinsics=True))
    assert seq.sensor.K_source.startswith("guess")
    # accepted, it then fails on the missing depth (no checkpoint): the auto-depth rule's message
    with pytest.raises(ValueError, match="monocular mode needs --checkpoint"):
        run_vo(seq, VOConfig(size=(128, 96), accept_guessed_intrinsics=True), tmp_path / "out", progress=False)


def test_a_negative_trajectory_flush_interval_is_refused():
    with pytest.raises(ValueError, match=r"trajectory_flush_s must be >= 0"):
        apply_overrides(VOConfig(), {"output.trajectory_flush_s": -0.5})
    assert apply_overrides(VOConfig(), {"output.trajectory_flush_s": 0.0}).output.trajectory_flush_s == 0.0
