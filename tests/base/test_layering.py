"""The dependency graph's bottom: scvo_base imports no project package, sequences never imports depth."""

import subprocess
import sys

PROJECT = ("scvo", "sequences", "depth", "training", "vo")


def _loaded_after(stmt: str) -> set[str]:
    code = f"import sys; {stmt}; print(' '.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    return set(out.split())


def _top(mods: set[str]) -> set[str]:
    return {m.split(".")[0] for m in mods}


def test_scvo_base_imports_no_project_package_and_no_torch():
    top = _top(_loaded_after("import scvo_base.config, scvo_base.jsonio, scvo_base.intrinsics"))
    assert not top & set(PROJECT)
    assert "torch" not in top


def test_sequences_does_not_import_depth_training_or_vo():
    top = _top(_loaded_after("import sequences, sequences.synth, sequences.synth.generate"))
    assert not top & {"depth", "training", "vo", "scvo"}
