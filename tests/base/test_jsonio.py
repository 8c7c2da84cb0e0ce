"""jsonable / write_json: strict JSON (no NaN), numpy and Path values, atomic writes."""

import json
import math
from pathlib import Path

import numpy as np

from scvo_base.jsonio import jsonable, write_json


def test_jsonable_converts_numpy_paths_tuples_and_non_finite():
    data = {
        1: np.float32(0.5),
        "a": np.arange(3),
        "p": Path("/x/y"),
        "t": (np.int64(2), float("nan")),
        "nested": {"inf": float("inf"), "arr": np.array([1.0, np.nan])},
    }
    out = jsonable(data)
    assert out == {"1": 0.5, "a": [0, 1, 2], "p": "/x/y", "t": [2, None], "nested": {"inf": None, "arr": [1.0, None]}}
    json.dumps(out, allow_nan=False)  # strict JSON


def test_write_json_is_strict_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "m.json"
    write_json(path, {"x": math.nan, "y": np.float64(1.25)})
    assert json.loads(path.read_text()) == {"x": None, "y": 1.25}
    assert [p.name for p in tmp_path.iterdir()] == ["m.json"]
