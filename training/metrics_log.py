"""Training logs: ``metrics.csv`` (always) and an optional rerun recording of validation samples.

metrics.csv has one fixed header (``COLUMNS``); a ``split`` column says whether a row is a training
window (means over ``optim.log_every`` iterations) or a validation; cells that do not apply are
empty. On resume, rows after the resumed iteration (written after the last checkpoint by the run
that stopped) are dropped, so the file never holds two histories.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np

from training.objective import TERMS

TRAIN_COLUMNS = ("total", *TERMS, "valid_fraction", "grad_norm")
VAL_COLUMNS = tuple(f"val_{c}" for c in ("total", *TERMS)) + (
    "val_abs_rel", "val_a1", "val_dynamic_abs_rel", "val_static_abs_rel", "val_images")
COLUMNS = ("iteration", "split", "epoch", "time_s", "lr", "it_per_s", *TRAIN_COLUMNS, *VAL_COLUMNS, "skipped_steps")


class CsvLog:
    def __init__(self, path: str | os.PathLike, resume_iteration: int | None = None):
        self.path = Path(path)
        if resume_iteration is not None and self.path.exists():
            self._truncate_after(resume_iteration)
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._f = open(self.path, "a", newline="")
        self._w = csv.DictWriter(self._f, fieldnames=COLUMNS, extrasaction="ignore")
        if new:
            self._w.writeheader()
            self._f.flush()

    def _truncate_after(self, iteration: int) -> None:
        with open(self.path, newline="") as f:
            rows = list(csv.DictReader(f))
        kept = [r for r in rows if r.get("iteration", "").isdigit() and int(r["iteration"]) <= iteration]
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore")
            w.writeheader()
            w.writerows(kept)
        os.replace(tmp, self.path)

    def write(self, row: dict) -> None:
        out = {}
        for k, v in row.items():
            if isinstance(v, float):
                out[k] = f"{v:.6g}" if np.isfinite(v) else str(v)
            else:
                out[k] = v
        self._w.writerow(out)
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def read_metrics(path: str | os.PathLike) -> list[dict]:
    """metrics.csv rows as dicts with numbers parsed (empty cells dropped)."""
    rows = []
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            row = {}
            for k, v in r.items():
                if v in ("", None):
                    continue
                if k == "split":
                    row[k] = v
                    continue
                try:
                    row[k] = int(v) if v.lstrip("-").isdigit() else float(v)
                except ValueError:
                    row[k] = v
            rows.append(row)
    return rows


class RerunTrainLog:
    """Validation samples (image, predicted depth, GT depth, M_s) and scalars in a .rrd file."""

    def __init__(self, path: str | os.PathLike):
        import rerun as rr

        self._rr = rr
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._rec = rr.RecordingStream("scvo-train")
        self._rec.save(self.path)

    def log_sample(self, iteration: int, image: np.ndarray, depth: np.ndarray, gt_depth: np.ndarray | None = None,
                   self_discovered_mask: np.ndarray | None = None) -> None:
        rr, rec = self._rr, self._rec
        rec.set_time("iteration", sequence=int(iteration))
        img = np.asarray(image)
        if img.dtype != np.uint8:
            img = (np.clip(img, 0, 1) * 255).astype(np.uint8)
        rec.log("val/image", rr.Image(img))
        rec.log("val/depth", rr.DepthImage(np.asarray(depth, dtype=np.float32), meter=1.0))
        if gt_depth is not None:
            rec.log("val/gt_depth", rr.DepthImage(np.asarray(gt_depth, dtype=np.float32), meter=1.0))
        if self_discovered_mask is not None:
            m = (np.clip(np.asarray(self_discovered_mask), 0, 1) * 255).astype(np.uint8)
            rec.log("val/self_discovered_mask", rr.Image(m))

    def log_scalars(self, iteration: int, values: dict[str, float], prefix: str) -> None:
        rr, rec = self._rr, self._rec
        rec.set_time("iteration", sequence=int(iteration))
        for k, v in values.items():
            if v is not None and np.isfinite(v):
                rec.log(f"{prefix}/{k}", rr.Scalars(float(v)))

    def close(self) -> None:
        self._rec.flush()
