"""Seeding, per-sample generators and RNG state capture for exact resume.

Randomness in a training step comes from three places, each reproducible on its own:
- augmentation and data order: ``np.random.default_rng([data.seed, epoch, index])`` and the
  DistributedSampler's (seed, epoch) permutation (training.data);
- the losses' pair sampling: ``sample_generator(seed, epoch, index)``, one torch.Generator per
  snippet, so a snippet draws the same pairs whichever batch, rank or worker it lands in;
- the global Python / numpy / torch generators (network init; anything a library draws): seeded
  once, and their states saved in every checkpoint and restored on resume.
"""

from __future__ import annotations

import random

import numpy as np
import torch

_TRAIN, _VAL, _BATCH = 0, 1, 2


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def _derive(*words: int) -> int:
    return int(np.random.SeedSequence([int(w) for w in words]).generate_state(1, np.uint64)[0] >> 1)


def sample_generator(seed: int, epoch: int, index: int) -> torch.Generator:
    """The pair-sampling generator of training snippet ``index`` in ``epoch``."""
    return torch.Generator().manual_seed(_derive(seed, _TRAIN, epoch, index))


def val_generator(seed: int, index: int) -> torch.Generator:
    """Validation snippet ``index``: the same pairs at every validation, so losses compare."""
    return torch.Generator().manual_seed(_derive(seed, _VAL, index))


def batch_generator(seed: int, iteration: int, rank: int) -> torch.Generator:
    """One generator per batch (``optim.loss_reduction = "batch"``)."""
    return torch.Generator().manual_seed(_derive(seed, _BATCH, iteration, rank))


def capture_rng_state() -> dict:
    """Python, numpy and torch (CPU and every CUDA device) RNG states, checkpoint-safe (plain
    values and tensors only)."""
    version, internal, gauss = random.getstate()
    np_state = np.random.get_state(legacy=False)
    state = {
        "python": {"version": version, "state": list(internal), "gauss": gauss},
        "numpy": {
            "bit_generator": np_state["bit_generator"],
            "key": torch.from_numpy(np.asarray(np_state["state"]["key"], dtype=np.int64)),
            "pos": int(np_state["state"]["pos"]),
            "has_gauss": int(np_state["has_gauss"]),
            "gauss": float(np_state["gauss"]),
        },
        "torch": torch.get_rng_state(),
        "cuda": [s for s in torch.cuda.get_rng_state_all()] if torch.cuda.is_available() else [],
    }
    return state


def restore_rng_state(state: dict) -> None:
    py = state["python"]
    random.setstate((int(py["version"]), tuple(int(v) for v in py["state"]), py["gauss"]))
    n = state["numpy"]
    np.random.set_state({
        "bit_generator": n["bit_generator"],
        "state": {"key": n["key"].numpy().astype(np.uint32), "pos": int(n["pos"])},
        "has_gauss": int(n["has_gauss"]),
        "gauss": float(n["gauss"]),
    })
    torch.set_rng_state(state["torch"].cpu())
    cuda = state.get("cuda") or []
    if cuda and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in cuda[: torch.cuda.device_count()]])
