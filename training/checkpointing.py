"""Training checkpoints on top of ``depth.save_checkpoint``: resume state, snapshots, best model.

Files in the run folder:
- ``last.ckpt``: written every ``optim.checkpoint_every`` iterations and at the end; ``extra``
  holds the resume state (``RESUME_KEYS``);
- ``best.ckpt``: the weights of the best validation so far (``extra``: iteration and the best
  value only; resume from last.ckpt);
- ``iter_NNNNNNN.ckpt``: the newest ``optim.keep_last`` snapshots of last.ckpt.
Every file is written atomically by ``depth.save_checkpoint`` (a crash never leaves half a file) and
is a normal scvo checkpoint: ``depth.load_checkpoint`` and ``scvo run`` accept it.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from depth.checkpoint import save_checkpoint

LAST = "last.ckpt"
BEST = "best.ckpt"
RESUME_KEYS = ("iteration", "optimizer", "scaler", "rng", "best", "elapsed_s", "world_size", "batch_size",
               "steps_per_epoch", "skipped_steps")


def write_checkpoint(path: Path, depth_net, pose_net, training_config: dict, extra: dict, metadata: dict) -> Path:
    missing = [k for k in RESUME_KEYS if k not in extra]
    if missing:
        raise ValueError(f"resume state lacks {', '.join(missing)}")
    return save_checkpoint(path, depth_net, pose_net, training_config=training_config, metadata=metadata, extra=extra)


def snapshot(out_dir: Path, iteration: int, keep: int) -> Path | None:
    """Copy last.ckpt to iter_NNNNNNN.ckpt (atomically) and keep only the newest ``keep`` of them."""
    if keep <= 0:
        return None
    src = out_dir / LAST
    dst = out_dir / f"iter_{iteration:07d}.ckpt"
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
    try:
        shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
    except OSError as exc:  # disk full: no half snapshot left behind; last.ckpt itself is complete
        raise OSError(exc.errno, f"{dst}: could not write the snapshot of {src.name} ({exc.strerror}); "
                                 f"{src} is complete") from None
    finally:
        if tmp.exists():
            tmp.unlink()
    snaps = sorted(out_dir.glob("iter_*.ckpt"))
    for old in snaps[:-keep]:
        old.unlink()
    return dst


def resume_state(ckpt, path: Path) -> dict:
    """The ``extra`` of a loaded checkpoint, checked to be a trainer's resume state."""
    extra = ckpt.extra or {}
    missing = [k for k in RESUME_KEYS if k not in extra]
    if missing:
        raise ValueError(
            f"{path}: not a resumable training checkpoint (its resume state lacks {', '.join(missing)}); "
            "use init.checkpoint to start a new run from its weights"
        )
    return extra
