"""The dependency graph's bottom: scvo_base imports no project package (nor torch), and sequences
never imports depth, training or vo."""

import subprocess
import sys

PROJECT = {"scvo", "sequences", "depth", "training", "vo"}

_CODE = """
import sys
def top():
    return sorted({m.split('.')[0] for m in sys.modules})
import scvo_base.config, scvo_base.jsonio, scvo_base.intrinsics
print(' '.join(top()))
import sequences, sequences.synth, sequences.synth.generate
print(' '.join(top()))
"""


def test_bottom_package_and_sequences_import_nothing_above_them():
    out = subprocess.run([sys.executable, "-c", _CODE], check=True, capture_output=True, text=True).stdout
    base, seq = (set(line.split()) for line in out.splitlines())
    assert not base & PROJECT and "torch" not in base
    assert not seq & {"depth", "training", "vo", "scvo"}
    assert "sequences" in seq and "scvo_base" in seq  # the check saw the imports
