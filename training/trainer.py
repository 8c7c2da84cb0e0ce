"""The SC-Depth V1 / SC-DepthV3 trainer: iteration-based Adam on snippets, validation, checkpoints,
exact resume, DistributedDataParallel.

One step: DepthNet once on the target and both references (one batch), PoseNet once for both
directions of both references (one batch of 4B pairs), ``compute_objective``, backward, Adam.
With ``optim.loss_reduction = "sample"`` (default) the objective is evaluated per snippet with the
snippet's own pair-sampling generator and averaged over the batch: a snippet contributes the same
whichever batch or rank it is in, so two DDP ranks with batch B compute what one process with 2B
computes (with BatchNorm statistics synchronised, see ``training.distributed``).

Exactness of ``resume``: the data order is a function of (data.seed, epoch), augmentation of
(data.seed, epoch, index), the losses' pairs of (optim.seed, epoch, index); a checkpoint stores the
weights, the Adam and GradScaler state, the global RNG states and the iteration. Resuming at
iteration i re-enters epoch i // steps_per_epoch at its (i % steps_per_epoch)-th batch, so
train(N) and train(N/2) + resume + train(N/2) produce the same losses and weights.

A non-finite loss term, total or gradient stops training with ``NonFiniteLossError`` naming the
iteration and what went non-finite; no checkpoint is written with those weights, the last good
``last.ckpt`` stays. (With float16 AMP on CUDA a non-finite *gradient* is the GradScaler's business:
it skips that step and lowers its scale, counted as ``skipped_steps``.)
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from depth.checkpoint import save_checkpoint
from scvo_base.config import config_to_dict, save_config
from depth.geometry import pose_vec_to_mat
from training import distributed as D
from training.checkpointing import BEST, LAST, resume_state, snapshot, write_checkpoint
from training.config import TrainConfig, check_resume_compatible, resolve_config
from training.depth_metrics import DepthMetricsAccumulator, evaluate_depth_image
from training.metrics_log import CsvLog, RerunTrainLog
from training.objective import TERMS, compute_objective
from training.rng import (
    batch_generator,
    capture_rng_state,
    restore_rng_state,
    sample_generator,
    seed_everything,
    val_generator,
)

EXIT_DIVERGED = 3  # `scvo train` exit code when the loss went non-finite


class NonFiniteLossError(ValueError):
    """The loss or the gradients became NaN/Inf; ``iteration`` and ``what`` say where."""

    def __init__(self, iteration: int, what: list[str], last_checkpoint: Path | None):
        self.iteration, self.what, self.last_checkpoint = iteration, what, last_checkpoint
        kept = f"the last good checkpoint is {last_checkpoint}" if last_checkpoint else "no checkpoint was written yet"
        super().__init__(
            f"training stopped at iteration {iteration}: non-finite {', '.join(what)}; "
            f"no checkpoint was written with these weights, {kept} (lower optim.lr, set optim.grad_clip, "
            "or check the data)"
        )


@dataclass
class TrainResult:
    out_dir: Path
    iterations: int  # the iteration reached
    history: list[dict] = field(default_factory=list)  # this process's steps: {iteration, total, <terms>}
    validations: list[dict] = field(default_factory=list)
    best_value: float | None = None
    best_iteration: int | None = None
    wall_s: float = 0.0
    skipped_steps: int = 0


class _Nets(nn.Module):
    """Both networks in one module, so one DistributedDataParallel wrapper syncs both."""

    def __init__(self, depth_net: nn.Module, pose_net: nn.Module, num_scales: int):
        super().__init__()
        self.depth_net, self.pose_net = depth_net, pose_net
        self.num_scales = num_scales  # depth scales the loss uses

    def forward(self, images: torch.Tensor, pose_a: torch.Tensor, pose_b: torch.Tensor):
        depths = self.depth_net(images)
        if isinstance(depths, list):  # train mode; return only what the loss uses, so DDP sees unused heads
            depths = depths[: self.num_scales]
        return depths, self.pose_net(pose_a, pose_b)


class _SkipFirst(torch.utils.data.Sampler):
    """Wraps the loader's DistributedSampler; drops the first ``skip`` indices of the next epoch
    (resume in the middle of an epoch without loading the batches already trained on)."""

    def __init__(self, inner):
        self.inner, self.skip = inner, 0

    def set_epoch(self, epoch: int) -> None:
        self.inner.set_epoch(epoch)

    def __iter__(self):
        skip, self.skip = self.skip, 0
        it = iter(self.inner)
        for _ in range(skip):
            next(it, None)
        return it

    def __len__(self) -> int:
        return len(self.inner)


def _resolve_device(name: str, env: D.DistEnv) -> torch.device:
    from depth.predictor import resolve_device

    device = resolve_device(name)
    if device.type == "cuda" and env.distributed and device.index is None:
        device = torch.device("cuda", env.local_rank)
    return device


class Trainer:
    """``Trainer(cfg).fit()`` trains and returns a ``TrainResult``; see the module docstring.

    ``resume=True`` continues ``cfg.out_dir/last.ckpt`` (its config must equal ``cfg`` up to
    ``training.config.RESUMABLE_CHANGES``). ``splits`` injects prebuilt ``DataSplits`` (tests,
    benches); by default they are built from ``cfg.data`` (rank 0 first, so it alone fills caches).
    """

    def __init__(self, cfg: TrainConfig, *, resume: bool = False, env: D.DistEnv | None = None, splits=None):
        if not cfg.out_dir:
            raise ValueError("out_dir is empty: give the folder for checkpoints and logs (--out DIR)")
        self.cfg = cfg
        self.env = env or D.env_from_torchrun()
        self.device = _resolve_device(cfg.optim.device, self.env)
        if cfg.optim.threads:
            torch.set_num_threads(cfg.optim.threads)
        D.init_distributed(self.env, self.device)
        self.out_dir = Path(cfg.out_dir)
        self.is_main = self.env.is_main
        last = self.out_dir / LAST
        ckpt = None
        if resume:
            from depth.checkpoint import load_checkpoint

            if not last.exists():
                raise ValueError(f"--resume: {last} not found (nothing to resume in {self.out_dir})")
            ckpt = load_checkpoint(last, map_location="cpu", build=False)
            saved = resolve_config(base=ckpt.training_config or {})
            check_resume_compatible(saved, cfg)
        elif last.exists():
            raise ValueError(f"{self.out_dir} already holds a run ({LAST}); use --resume to continue it or a new --out")
        if self.is_main:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        seed_everything(cfg.optim.seed)

        self.splits = splits if splits is not None else self._build_data()
        self._make_loaders()
        self._make_model()
        self.optimizer = torch.optim.Adam(
            [p for p in self.nets.parameters() if p.requires_grad],
            lr=cfg.optim.lr, betas=tuple(cfg.optim.betas), weight_decay=cfg.optim.weight_decay,
            fused=True,  # one kernel over all parameters: measured 4x faster than the default on CPU
        )
        self.amp = cfg.optim.amp and self.device.type == "cuda"
        # CPU bf16 autocast of the networks (optim.cpu_precision); the losses always run in float32
        self.cpu_bf16 = self.device.type == "cpu" and cfg.optim.cpu_precision == "bfloat16"
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp)

        self.iteration = 0
        self.elapsed_s = 0.0
        self.inference_metadata: dict = {}  # added to OUT/model.ckpt's metadata (write_inference)
        self.best_value: float | None = None
        self.best_iteration: int | None = None
        self.skipped_steps = 0
        if ckpt is not None:
            self._load_resume(ckpt, last)
        self.last_checkpoint: Path | None = last if ckpt is not None else None
        self.csv = None
        self.rerun = None
        if self.is_main:
            save_config(cfg, self.out_dir / "config.yaml")
            self.csv = CsvLog(self.out_dir / "metrics.csv", resume_iteration=self.iteration if resume else None)
            if cfg.log.rerun:
                self.rerun = RerunTrainLog(cfg.log.rerun)

    # --- setup ----------------------------------------------------------------------------------

    def _build_data(self):
        from training.data import build_datasets

        need = self.cfg.needs_pseudo_depth
        splits = None
        if self.is_main:  # rank 0 fills the frame / motion / pseudo-depth caches ...
            splits = build_datasets(self.cfg.data, require_pseudo_depth=need, progress=self.cfg.log.progress)
        D.barrier()
        if not self.is_main:  # ... the others read them
            splits = build_datasets(self.cfg.data, require_pseudo_depth=need, progress=False)
        return splits

    def _make_loaders(self):
        from training.data import make_loader

        cfg, env = self.cfg, self.env
        self.train_loader = make_loader(
            self.splits.train, cfg.optim.batch_size, shuffle=True, seed=cfg.data.seed,
            num_workers=cfg.data.num_workers, rank=env.rank, world_size=env.world_size,
        )
        self._skipper = _SkipFirst(self.train_loader.sampler.inner)
        self.train_loader.sampler.inner = self._skipper
        self.steps_per_epoch = len(self.train_loader)
        if self.steps_per_epoch == 0:
            raise ValueError(f"{len(self.splits.train)} training snippets make no batch of {cfg.optim.batch_size}")
        self.val_loader = None
        if cfg.optim.val_every and (self.splits.val is None or not len(self.splits.val)) and self.is_main:
            warnings.warn(f"optim.val_every = {cfg.optim.val_every} but there is no validation split "
                          f"(data.val_split = {cfg.data.val_split!r}): no validation, no best.ckpt", stacklevel=2)
        if self.splits.val is not None and len(self.splits.val) and self.is_main:
            # rank 0 validates alone (the others wait at a barrier): one process, no padding
            self.val_loader = make_loader(self.splits.val, cfg.optim.batch_size, shuffle=False, num_workers=0,
                                          rank=0, world_size=1, drop_last=False)

    def _make_model(self):
        from depth.checkpoint import load_checkpoint
        from depth.depth_net import DepthNet
        from depth.pose_net import PoseNet

        cfg = self.cfg
        depth_net, pose_net = DepthNet(cfg.model), PoseNet(cfg.model)
        if cfg.init.imagenet_encoder:
            depth_net.load_imagenet_encoder(cfg.init.imagenet_encoder)
            pose_net.load_imagenet_encoder(cfg.init.imagenet_encoder)
        if cfg.init.checkpoint:
            src = load_checkpoint(cfg.init.checkpoint, build=False)
            # the nets are fully convolutional: weights trained at one input size initialise another
            theirs, ours = (dict(config_to_dict(m), width=0, height=0) for m in (src.model_config, cfg.model))
            if theirs != ours:
                raise ValueError(f"{cfg.init.checkpoint}: its model config {config_to_dict(src.model_config)} "
                                 f"differs from this run's {config_to_dict(cfg.model)}")
            depth_net.load_state_dict(src.depth_state_dict)
            pose_net.load_state_dict(src.pose_state_dict)
        self.depth_net = depth_net.to(self.device).train()
        self.pose_net = pose_net.to(self.device).train()
        # channels-last (oneDNN's native layout; optim.channels_last, off by default: no faster on the AVX2
        # CPU measured, benches/bench_train.py); set before the optimiser and DDP see the parameters
        self.channels_last = cfg.optim.channels_last and self.device.type == "cpu"
        if self.channels_last:
            self.depth_net.to(memory_format=torch.channels_last)
            self.pose_net.to(memory_format=torch.channels_last)
        nets = _Nets(self.depth_net, self.pose_net, cfg.loss.num_scales)
        self.nets = nets
        self.model = nets
        if self.env.distributed:
            D.convert_sync_batchnorm(nets, self.device)
            self.depth_net, self.pose_net = nets.depth_net, nets.pose_net
            # heads of scales the loss does not use get no gradient
            unused = cfg.model.num_scales > cfg.loss.num_scales
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.model = nn.parallel.DistributedDataParallel(nets, device_ids=ids, find_unused_parameters=unused)

    def _load_resume(self, ckpt, path: Path):
        extra = resume_state(ckpt, path)
        if int(extra["world_size"]) != self.env.world_size:
            raise ValueError(f"{path}: saved by {extra['world_size']} process(es), resumed with {self.env.world_size}: "
                             "the data order would differ; resume with the same number of processes")
        if int(extra["steps_per_epoch"]) != self.steps_per_epoch:
            raise ValueError(f"{path}: {extra['steps_per_epoch']} steps per epoch when saved, {self.steps_per_epoch} now "
                             "(the training data changed); start a new run")
        self.depth_net.load_state_dict(ckpt.depth_state_dict)
        self.pose_net.load_state_dict(ckpt.pose_state_dict)
        self.optimizer.load_state_dict(extra["optimizer"])
        if extra["scaler"]:
            self.scaler.load_state_dict(extra["scaler"])
        restore_rng_state(extra["rng"])
        self.iteration = int(extra["iteration"])
        self.elapsed_s = float(extra["elapsed_s"])
        self.skipped_steps = int(extra["skipped_steps"])
        best = extra["best"] or {}
        self.best_value = best.get("value")
        self.best_iteration = best.get("iteration")

    # --- one step -------------------------------------------------------------------------------

    def _forward(self, model, batch: dict, num_scales: int):
        """Depths (per scale, split into target and references) and both pose directions."""
        dev = self.device
        tgt = batch["tgt"].to(dev, non_blocking=True)
        refs_all = batch["refs"].to(dev, non_blocking=True)
        b, r = tgt.shape[0], refs_all.shape[1]
        refs = [refs_all[:, i] for i in range(r)]
        images = torch.cat([tgt, *refs], 0)
        pose_a = torch.cat([tgt] * r + refs, 0)  # tgt -> ref_i gives T_ref_tgt; ref_i -> tgt gives T_tgt_ref
        pose_b = torch.cat(refs + [tgt] * r, 0)
        if self.channels_last:
            images, pose_a, pose_b = (x.contiguous(memory_format=torch.channels_last) for x in (images, pose_a, pose_b))
        if self.cpu_bf16:
            autocast = torch.autocast("cpu", dtype=torch.bfloat16)
        else:
            autocast = torch.autocast("cuda", dtype=torch.float16, enabled=self.amp)
        with autocast:
            depths, vecs = model(images, pose_a, pose_b)
        if isinstance(depths, torch.Tensor):  # eval mode: full resolution only
            depths = [depths]
        depths = [d.float() for d in depths[:num_scales]]
        T = pose_vec_to_mat(vecs.float())
        depth_tgt = [d[:b] for d in depths]
        depth_refs = [[d[(i + 1) * b:(i + 2) * b] for d in depths] for i in range(r)]
        T_ref_tgt = [T[i * b:(i + 1) * b] for i in range(r)]
        T_tgt_ref = [T[(r + i) * b:(r + i + 1) * b] for i in range(r)]
        K = batch["K"].to(dev, non_blocking=True).float()
        pseudo = batch.get("pseudo_depth")
        pseudo = pseudo.to(dev, non_blocking=True) if pseudo is not None else None
        return tgt, refs, K, depth_tgt, depth_refs, T_ref_tgt, T_tgt_ref, pseudo

    def _objective(self, inputs, loss_cfg, generators):
        """(total, terms, ObjectiveOutput(s)) with the configured reduction: ``generators`` is a list,
        one per sample ("sample": a list of outputs comes back), or one generator ("batch": one output)."""
        tgt, refs, K, depth_tgt, depth_refs, T_ref_tgt, T_tgt_ref, pseudo = inputs
        if not isinstance(generators, list):
            out = compute_objective(tgt, refs, K, depth_tgt, depth_refs, T_ref_tgt, T_tgt_ref, pseudo, loss_cfg, generators)
            return out.total, dict(out.terms), out
        outs = []
        for j, gen in enumerate(generators):
            s = slice(j, j + 1)
            outs.append(compute_objective(
                tgt[s], [x[s] for x in refs], K[s], [d[s] for d in depth_tgt], [[d[s] for d in dr] for dr in depth_refs],
                [T[s] for T in T_ref_tgt], [T[s] for T in T_tgt_ref], None if pseudo is None else pseudo[s],
                loss_cfg, gen,
            ))
        total = torch.stack([o.total for o in outs]).mean()
        terms = {t: torch.stack([o.terms[t] for o in outs]).mean() for t in TERMS}
        return total, terms, outs

    def _generators(self, batch: dict, epoch: int):
        seed = self.cfg.optim.seed
        if self.cfg.optim.loss_reduction == "batch":
            return batch_generator(seed, self.iteration, self.env.rank)
        return [sample_generator(seed, epoch, int(i)) for i in batch["index"].tolist()]

    def _step(self, batch: dict, epoch: int) -> dict:
        cfg = self.cfg
        inputs = self._forward(self.model, batch, cfg.loss.num_scales)
        total, terms, outs = self._objective(inputs, cfg.loss, self._generators(batch, epoch))
        outs = outs if isinstance(outs, list) else [outs]
        valid = torch.stack([o.diagnostics["valid_fraction"] for o in outs]).mean()
        # one all-reduce carries every logged number (and makes every rank agree on a NaN)
        local = torch.stack([total.detach(), *(terms[t].detach() for t in TERMS), valid.detach()]).float()
        reduced = D.all_reduce_mean(local).cpu()
        # monitored (inactive) terms may be non-finite without harm; the trained ones may not
        trained = {"total": True, **outs[0].active}
        bad = [n for n, v in zip(("total", *TERMS), reduced[:-1].tolist()) if trained[n] and not math.isfinite(v)]
        if bad:
            raise NonFiniteLossError(self.iteration + 1, [f"loss term {b}" for b in bad], self.last_checkpoint)

        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(total).backward()
        self.scaler.unscale_(self.optimizer)
        norms = {}
        for name, net in (("depth_net", self.depth_net), ("pose_net", self.pose_net)):
            grads = [p.grad for p in net.parameters() if p.grad is not None]
            norms[name] = float(torch.nn.utils.get_total_norm(grads)) if grads else 0.0
        grad_norm = math.sqrt(sum(v * v for v in norms.values()))
        bad = [f"gradients of {n}" for n, v in norms.items() if not math.isfinite(v)]
        if bad and not self.amp:
            raise NonFiniteLossError(self.iteration + 1, bad, self.last_checkpoint)
        if cfg.optim.grad_clip > 0 and not bad:
            torch.nn.utils.clip_grad_norm_(self.nets.parameters(), cfg.optim.grad_clip)
        scale_before = self.scaler.get_scale() if self.amp else None
        self.scaler.step(self.optimizer)
        self.scaler.update()
        if self.amp and self.scaler.get_scale() < scale_before:
            self.skipped_steps += 1
        values = dict(zip(("total", *TERMS, "valid_fraction"), reduced.tolist()))
        values["grad_norm"] = grad_norm
        return values

    # --- validation -----------------------------------------------------------------------------

    @torch.no_grad()
    def validate(self) -> dict | None:
        """Validation objective (full-resolution depth, fixed pairs) and, where the validation
        frames have GT depth, AbsRel / δ1 (and the dynamic/static split with masks). Rank 0 only."""
        if self.val_loader is None:
            return None
        cfg = self.cfg
        loss_cfg = dataclasses.replace(cfg.loss, num_scales=1)
        self.nets.eval()
        sums = {t: 0.0 for t in ("total", *TERMS)}
        n_samples = 0
        acc = DepthMetricsAccumulator()
        sample = None
        try:
            for k, batch in enumerate(self.val_loader):
                if cfg.optim.val_batches and k >= cfg.optim.val_batches:
                    break
                inputs = self._forward(self.nets, batch, 1)
                gens = [val_generator(cfg.optim.seed, int(i)) for i in batch["index"].tolist()]
                _, _, outs = self._objective(inputs, loss_cfg, gens)
                for o in outs:
                    sums["total"] += float(o.total)
                    for t in TERMS:
                        sums[t] += float(o.terms[t])
                n_samples += len(outs)
                depth = inputs[3][0][:, 0].cpu().numpy()
                if "depth_gt" in batch:
                    gt = batch["depth_gt"][:, 0].numpy()
                    masks = batch["mask"][:, 0].numpy() > 0.5 if "mask" in batch else None
                    has_mask = batch["has_mask"].tolist() if "has_mask" in batch else [False] * len(gt)
                    for j, ok in enumerate(batch["has_depth_gt"].tolist()):
                        if ok:
                            err = evaluate_depth_image(
                                depth[j], gt[j], max_depth=cfg.log.val_max_depth, min_depth=cfg.log.val_min_depth,
                                dynamic_mask=masks[j] if has_mask[j] else None,
                            )
                            acc.add(err, has_mask=has_mask[j])
                if sample is None:
                    gt0 = batch["depth_gt"][0, 0].numpy() if "depth_gt" in batch and bool(batch["has_depth_gt"][0]) else None
                    sample = (batch["tgt"][0].permute(1, 2, 0).numpy(), depth[0], gt0,
                              outs[0].self_discovered_mask[0, 0].cpu().numpy())
        finally:
            self.nets.train()
        result = {f"val_{t}": v / max(n_samples, 1) for t, v in sums.items()}
        result["val_images"] = n_samples
        if len(acc):
            s = acc.summary()
            result["val_abs_rel"], result["val_a1"] = s["abs_rel"], s["a1"]
            for region in ("dynamic", "static"):
                if region in s and s[region]["abs_rel"] is not None:
                    result[f"val_{region}_abs_rel"] = s[region]["abs_rel"]
        if self.rerun is not None and sample is not None:
            self.rerun.log_sample(self.iteration, *sample)
            self.rerun.log_scalars(self.iteration, {k[4:]: v for k, v in result.items() if k != "val_images"}, "val")
        return result

    def _best_value(self, val: dict) -> tuple[str, float] | None:
        metric = self.cfg.optim.best_metric
        if metric == "auto":
            metric = "abs_rel" if "val_abs_rel" in val else "loss"
        key = "val_abs_rel" if metric == "abs_rel" else "val_total"
        if key not in val:
            raise ValueError(f"optim.best_metric = {self.cfg.optim.best_metric!r} but the validation frames have no GT depth")
        return metric, float(val[key])

    # --- checkpoints ----------------------------------------------------------------------------

    def _best_record(self) -> dict | None:
        if self.best_value is None:
            return None
        return {"value": self.best_value, "iteration": self.best_iteration, "metric": self.cfg.optim.best_metric}

    def _extra(self) -> dict:
        return {
            "iteration": self.iteration,
            "optimizer": self.optimizer.state_dict(),
            "scaler": self.scaler.state_dict() if self.amp else {},
            "rng": capture_rng_state(),
            "best": self._best_record(),
            "elapsed_s": self.elapsed_s,
            "world_size": self.env.world_size,
            "batch_size": self.cfg.optim.batch_size,
            "steps_per_epoch": self.steps_per_epoch,
            "skipped_steps": self.skipped_steps,
        }

    def _metadata(self) -> dict:
        return {
            "iteration": self.iteration,
            "mode": self.cfg.loss.mode,
            "data": [s.path for s in self.cfg.data.sequences],
            "train_snippets": len(self.splits.train),
        }

    def _write(self, name: str) -> Path:
        """last.ckpt with the full resume state; best.ckpt with the weights only (a third of the size)."""
        path = self.out_dir / name
        D.barrier()
        if self.is_main:
            if name == LAST:
                write_checkpoint(path, self.depth_net, self.pose_net, config_to_dict(self.cfg), self._extra(),
                                 self._metadata())
            else:
                extra = {"iteration": self.iteration, "best": self._best_record()}
                save_checkpoint(path, self.depth_net, self.pose_net, training_config=config_to_dict(self.cfg),
                                metadata=self._metadata(), extra=extra)
        D.barrier()
        return path

    # --- the loop -------------------------------------------------------------------------------

    def fit(self, time_budget_s: float | None = None) -> TrainResult:
        """Train to ``optim.iterations``, or until ``time_budget_s`` seconds of training (``elapsed_s``,
        kept across resumes) have passed; either way last.ckpt is written at the end. With a budget
        the progress bar counts seconds and shows the iteration and the time left."""
        from tqdm import tqdm

        from training.data import set_loader_epoch

        cfg, o = self.cfg, self.cfg.optim
        result = TrainResult(self.out_dir, self.iteration)
        budget = None if time_budget_s is None else float(time_budget_s)
        bar = tqdm(total=o.iterations if budget is None else round(budget),
                   initial=self.iteration if budget is None else min(round(self.elapsed_s), round(budget)),
                   desc=f"train {cfg.loss.mode}", unit="it" if budget is None else "s",
                   bar_format=None if budget is None else "{desc}: {percentage:3.0f}%|{bar}| {n}/{total} s{postfix}",
                   disable=not (self.is_main and cfg.log.progress), dynamic_ncols=True)
        out_of_time = budget is not None and self.elapsed_s >= budget
        window: list[dict] = []
        t_window = time.perf_counter()
        t_last = time.perf_counter()
        try:
            while self.iteration < o.iterations and not out_of_time:
                epoch, offset = divmod(self.iteration, self.steps_per_epoch)
                set_loader_epoch(self.train_loader, epoch)
                self._skipper.skip = offset * o.batch_size
                for batch in self.train_loader:
                    values = self._step(batch, epoch)
                    self.iteration += 1
                    now = time.perf_counter()
                    self.elapsed_s += now - t_last
                    t_last = now
                    result.history.append({"iteration": self.iteration, **values})
                    window.append(values)
                    if budget is None:
                        bar.update(1)
                    else:  # the budget is agreed by all ranks (their clocks differ)
                        out_of_time = bool(D.broadcast_object(self.elapsed_s >= budget))
                        bar.update(min(round(self.elapsed_s), round(budget)) - bar.n)
                    if self.is_main:
                        post = {k[:5]: f"{values[k]:.4f}" for k in ("total", *TERMS) if values[k] != 0.0}
                        if budget is not None:
                            post = {"it": self.iteration, **post, "left": f"{max(budget - self.elapsed_s, 0):.0f}s"}
                        bar.set_postfix(post, refresh=False)
                    if self.iteration % o.log_every == 0 or self.iteration == o.iterations or out_of_time:
                        self._log_window(window, epoch, now - t_window)
                        window, t_window = [], now
                    if o.val_every and self.iteration % o.val_every == 0:
                        self._validate_and_keep_best(result, epoch)
                        t_last = time.perf_counter()
                    if self.iteration % o.checkpoint_every == 0 or self.iteration == o.iterations or out_of_time:
                        self.last_checkpoint = self._write(LAST)
                        if self.is_main:
                            snapshot(self.out_dir, self.iteration, o.keep_last)
                        t_last = time.perf_counter()
                    if self.iteration >= o.iterations or out_of_time:
                        break
        finally:
            bar.close()
            if self.csv is not None:
                self.csv.close()
            if self.rerun is not None:
                self.rerun.close()
        if self.is_main and self.last_checkpoint is not None:
            self.write_inference()
        result.iterations = self.iteration
        result.best_value, result.best_iteration = self.best_value, self.best_iteration
        result.wall_s = self.elapsed_s
        result.skipped_steps = self.skipped_steps
        return result

    def write_inference(self) -> Path:
        """OUT/model.ckpt: the current weights only, float16 (a sixth of last.ckpt, no optimiser):
        what ``scvo run --checkpoint`` and ``DepthPredictor`` need. Written at the end of ``fit``."""
        from depth.checkpoint import INFERENCE_NAME, save_inference_checkpoint

        meta = {**self._metadata(), "train_s": round(self.elapsed_s, 1), **self.inference_metadata}
        return save_inference_checkpoint(self.out_dir / INFERENCE_NAME, self.depth_net, self.pose_net,
                                         training_config=config_to_dict(self.cfg), metadata=meta)

    def _log_window(self, window: list[dict], epoch: int, seconds: float) -> None:
        if not self.is_main or not window:
            return
        row = {k: float(np.mean([w[k] for w in window])) for k in window[0]}
        row.update(iteration=self.iteration, split="train", epoch=epoch, time_s=self.elapsed_s,
                   lr=self.optimizer.param_groups[0]["lr"], it_per_s=len(window) / max(seconds, 1e-9),
                   skipped_steps=self.skipped_steps)
        self.csv.write(row)
        if self.rerun is not None:
            self.rerun.log_scalars(self.iteration, {k: row[k] for k in ("total", *TERMS)}, "train")

    def _validate_and_keep_best(self, result: TrainResult, epoch: int) -> None:
        val = self.validate() if self.is_main else None
        improved = False
        if val is not None:
            result.validations.append({"iteration": self.iteration, **val})
            self.csv.write({"iteration": self.iteration, "split": "val", "epoch": epoch, "time_s": self.elapsed_s, **val})
            _, value = self._best_value(val)
            if self.best_value is None or value < self.best_value:
                self.best_value, self.best_iteration, improved = value, self.iteration, True
        improved = D.broadcast_object(improved)
        if improved:
            self._write(BEST)
