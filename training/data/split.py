"""Train/validation split, by whole sequences or by a frame range at the end of each sequence.

A range split leaves no frame in both parts: training targets use frames [0, N - n_val) only
(references included), validation targets frames [N - n_val, N) only.
"""

from __future__ import annotations

import math
from pathlib import Path


def range_split(num_frames: int, val_fraction: float) -> tuple[tuple[int, int], tuple[int, int]]:
    """((train start, stop), (val start, stop)) frame ranges: the last ``val_fraction`` is validation."""
    n_val = min(num_frames, max(1, math.ceil(num_frames * val_fraction)))
    return (0, num_frames - n_val), (num_frames - n_val, num_frames)


def _matches(entry: str, path: str, name: str) -> bool:
    if entry in (path, name):
        return True
    try:
        return Path(entry).resolve() == Path(path).resolve()
    except OSError:
        return False


def sequence_split(paths: list[str], names: list[str], val_sequences: list[str], val_fraction: float) -> list[bool]:
    """Per sequence: True if it is held out for validation.

    ``val_sequences`` entries match a sequence's path (as given or resolved) or its name; with none
    given, the last ``val_fraction`` of the sequences (at least one) are held out.
    """
    n = len(paths)
    if n < 2:
        raise ValueError(f"a split by sequence needs at least 2 sequences, got {n} (use val_split 'range')")
    if val_sequences:
        is_val = [any(_matches(e, p, nm) for e in val_sequences) for p, nm in zip(paths, names)]
        unknown = [e for e in val_sequences if not any(_matches(e, p, nm) for p, nm in zip(paths, names))]
        if unknown:
            raise ValueError(f"val_sequences {', '.join(map(repr, unknown))} match none of the sequences "
                             f"({', '.join(names)})")
    else:
        n_val = min(n - 1, max(1, round(n * val_fraction)))
        is_val = [i >= n - n_val for i in range(n)]
    if all(is_val):
        raise ValueError("every sequence is held out for validation; none is left for training")
    return is_val
