"""DataLoaders over SnippetDataset: deterministic, epoch-aware, DDP-ready, workers kept busy.

``make_loader`` wraps a ``DistributedSampler`` (also for a single process: one replica) in an
``EpochSampler`` that yields ``(index, epoch)`` keys. The epoch therefore travels with every index to
the workers — persistent workers keep their own copy of the dataset, so a ``dataset.set_epoch`` in
the main process would never reach them — and ``loader.sampler.set_epoch(e)`` (or
``set_loader_epoch``) reshuffles and redraws the augmentation, exactly as DDP training expects.
"""

from __future__ import annotations

import torch
from torch.utils.data import DataLoader, DistributedSampler, Sampler


class EpochSampler(Sampler):
    """Yields ``(index, epoch)`` for the indices of an inner sampler; ``set_epoch`` reaches both."""

    def __init__(self, inner: Sampler, epoch: int = 0):
        self.inner = inner
        self.epoch = int(epoch)
        self.set_epoch(epoch)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)
        if hasattr(self.inner, "set_epoch"):
            self.inner.set_epoch(self.epoch)

    def __iter__(self):
        epoch = self.epoch
        return ((int(i), epoch) for i in self.inner)

    def __len__(self) -> int:
        return len(self.inner)


def worker_init(worker_id: int) -> None:
    """One thread per worker: the workers are the parallelism (2 cores: 2 workers). Safe here because
    workers do not inherit a used OpenCV/OpenMP thread pool (see ``make_loader``)."""
    import cv2

    torch.set_num_threads(1)
    cv2.setNumThreads(1)


def make_loader(dataset, batch_size: int, *, shuffle: bool = True, seed: int | None = None,
                num_workers: int | None = None, rank: int = 0, world_size: int = 1, drop_last: bool | None = None,
                pin_memory: bool | None = None, prefetch_factor: int = 2, start_method: str = "forkserver") -> DataLoader:
    """A DataLoader for one rank of ``world_size``; call ``set_loader_epoch(loader, e)`` every epoch.

    Defaults: shuffled training order with ``drop_last`` (equal batches on every rank), the
    dataset's seed, ``cfg.num_workers`` persistent workers, pinned memory when CUDA is available.
    A validation loader (shuffle=False) keeps every sample; DistributedSampler pads it to a multiple
    of world_size by repeating a few.

    Workers are started with ``start_method`` "forkserver" (not fork): a child forked from a process
    whose OpenCV thread pool has run deadlocks in its first OpenCV call (seen here with
    ``cv2.setNumThreads``). The fork server imports torch, OpenCV and this package once, so starting
    a worker stays cheap, and persistent workers start once per loader.
    """
    if batch_size < 1:
        raise ValueError(f"batch size must be >= 1, got {batch_size}")
    seed = getattr(dataset, "seed", 0) if seed is None else seed
    num_workers = getattr(getattr(dataset, "cfg", None), "num_workers", 2) if num_workers is None else num_workers
    drop_last = shuffle if drop_last is None else drop_last
    if drop_last and len(dataset) < batch_size * world_size:
        raise ValueError(f"{len(dataset)} snippets cannot fill one batch of {batch_size} on {world_size} rank(s)")
    inner = DistributedSampler(dataset, num_replicas=world_size, rank=rank, shuffle=shuffle, seed=int(seed),
                               drop_last=drop_last)
    kwargs = {}
    if num_workers > 0:
        kwargs = dict(persistent_workers=True, prefetch_factor=prefetch_factor, worker_init_fn=worker_init,
                      multiprocessing_context=_worker_context(start_method))
    return DataLoader(
        dataset,
        batch_size=batch_size,
        sampler=EpochSampler(inner),
        num_workers=num_workers,
        drop_last=drop_last,
        pin_memory=torch.cuda.is_available() if pin_memory is None else pin_memory,
        **kwargs,
    )


def set_loader_epoch(loader: DataLoader, epoch: int) -> None:
    loader.sampler.set_epoch(epoch)


_PRELOAD = ["torch", "cv2", "numpy", "training.data.dataset"]


def _worker_context(start_method: str):
    import multiprocessing

    if start_method not in multiprocessing.get_all_start_methods():
        start_method = "spawn"  # Windows has neither fork nor forkserver
    ctx = multiprocessing.get_context(start_method)
    if start_method == "forkserver":
        ctx.set_forkserver_preload(_PRELOAD)
    return ctx
