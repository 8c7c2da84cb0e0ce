"""The bottom of the dependency graph: small helpers every package uses, importing none of them.

- ``scvo_base.config``: dataclass <-> dict/YAML (``config_to_dict``, ``config_from_dict``,
  ``apply_overrides``, ``load_config``, ``save_config``).
- ``scvo_base.jsonio``: ``jsonable`` (numpy/Path/NaN -> plain JSON values) and ``write_json``.
- ``scvo_base.intrinsics``: ``scale_intrinsics`` (the pixel-centre resize rule for K).

numpy and pyyaml only (no torch): ``sequences``, ``depth``, ``training`` and ``vo`` may all import it.
"""
