import importlib.util
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location("vo_align_scenes_mono", Path(__file__).resolve().parents[1] / "align_scenes.py")
scenes = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(scenes)


@pytest.fixture(scope="module")
def scene():
    return scenes.Scene()


@pytest.fixture(scope="module")
def sc():
    """The align_scenes module (K, pose, Scene)."""
    return scenes
