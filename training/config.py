"""``TrainConfig``: everything a training run needs, in one typed tree with one source of defaults.

    TrainConfig
      out_dir            where checkpoints, config.yaml and metrics.csv go
      model  ModelConfig (depth.config)      network size, depth range, training resolution
      data   DataConfig  (training.data)     sequences, frame skip, augmentation, pseudo-depth, split
      loss   LossConfig  (training.objective) V1/V3 mode, weights, ablation switches
      optim  OptimConfig                     Adam, iterations, batch, seed, device, AMP, schedule
      log    LogConfig                       progress bar, rerun recording, validation depth cap
      init   InitConfig                      optional ImageNet encoder / checkpoint initialisation

Resolution order: dataclass defaults <- ``--config FILE.yaml`` <- CLI flags (each a dotted key) <-
``--set key=value``. The resolved config is written to ``OUT/config.yaml`` and into every
checkpoint (``training_config``). The network resolution is ``model.width x model.height`` and
must equal ``data.width x data.height`` (``--size`` sets both).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from depth.config import ModelConfig
from scvo_base.config import apply_overrides, config_from_dict, config_to_dict, load_config
from training.data.config import DataConfig
from training.objective import LossConfig


@dataclass
class OptimConfig:
    lr: float = 1e-4  # Adam (method.md)
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 0.0
    iterations: int = 100_000  # optimiser steps (method.md: ~100k per dataset on a GPU)
    batch_size: int = 4  # per process (DDP: the global batch is batch_size x world size)
    seed: int = 0  # network init and the losses' pair sampling (data.seed drives augmentation/order)
    device: Literal["auto", "cpu", "cuda"] = "auto"
    threads: int = 0  # torch intra-op threads; 0 = torch's default
    amp: bool = True  # mixed precision (float16 autocast + GradScaler) on CUDA; ignored on CPU
    # CPU only: "bfloat16" autocasts the networks (their depth heads and the losses stay float32). Fast
    # only where the CPU has native bf16 (AMX / AVX512-BF16); emulated on an AVX2-only CPU it measured
    # 6-10x slower per step (benches/check_bf16_curve.py, benches/bench_train.py --variants scvo_bf16)
    cpu_precision: Literal["float32", "bfloat16"] = "float32"
    # CPU only: conv weights and inputs in channels-last layout. Off by default: measured no faster on an
    # AVX2 CPU (V3 320x256 batch 4: 1.14x the reference's CPU time with it, 1.08x without; benches/bench_train.py)
    channels_last: bool = False
    grad_clip: float = 0.0  # max total gradient norm; 0 = no clipping
    # "sample": the objective is evaluated per snippet (its own pair-sampling generator) and averaged,
    # so a batch of 2B equals two DDP ranks of B exactly. "batch": one call pooling every pixel of the
    # batch (SC-Depth's reduction; slightly faster, DDP then only approximates a larger batch).
    loss_reduction: Literal["sample", "batch"] = "sample"
    log_every: int = 10  # iterations per metrics.csv row (mean over the window)
    val_every: int = 1000  # iterations between validations (needs data.val_split != "none"); 0 = never
    val_batches: int = 20  # validation batches per validation (0 = the whole validation split)
    checkpoint_every: int = 1000  # iterations between last.ckpt writes (also written at the end)
    keep_last: int = 0  # also keep this many numbered iter_NNNNNNN.ckpt snapshots (0 = none)
    # best.ckpt criterion: "auto" = depth AbsRel when the validation frames have GT depth (as
    # sc_depth_pl's val_loss), else the validation objective; or force one of them
    best_metric: Literal["auto", "loss", "abs_rel"] = "auto"

    def __post_init__(self):
        checks = [
            (self.lr > 0, "optim.lr must be > 0"),
            (self.iterations >= 1, "optim.iterations must be >= 1"),
            (self.batch_size >= 1, "optim.batch_size must be >= 1"),
            (self.threads >= 0, "optim.threads must be >= 0"),
            (self.cpu_precision in ("float32", "bfloat16"), "optim.cpu_precision must be 'float32' or 'bfloat16'"),
            (self.grad_clip >= 0, "optim.grad_clip must be >= 0 (0 = off)"),
            (self.log_every >= 1, "optim.log_every must be >= 1"),
            (self.val_every >= 0, "optim.val_every must be >= 0"),
            (self.val_batches >= 0, "optim.val_batches must be >= 0"),
            (self.checkpoint_every >= 1, "optim.checkpoint_every must be >= 1"),
            (self.keep_last >= 0, "optim.keep_last must be >= 0"),
            (self.weight_decay >= 0, "optim.weight_decay must be >= 0"),
            (all(0 <= b < 1 for b in self.betas), "optim.betas must lie in [0, 1)"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ValueError(msg)


@dataclass
class LogConfig:
    progress: bool = True  # tqdm bar with each loss term (rank 0 only)
    rerun: str = ""  # "" = off; a .rrd path: log a sample image / depth / M_s at every validation
    val_max_depth: float = 10.0  # depth cap (m) of the validation AbsRel; 80 for KITTI
    val_min_depth: float = 0.1


@dataclass
class InitConfig:
    imagenet_encoder: str = ""  # local torchvision-format ResNet state dict for both encoders
    checkpoint: str = ""  # start from a scvo checkpoint's weights (not its optimiser; see --resume)


@dataclass
class TrainConfig:
    out_dir: str = ""
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    log: LogConfig = field(default_factory=LogConfig)
    init: InitConfig = field(default_factory=InitConfig)

    def __post_init__(self):
        if (self.model.width, self.model.height) != (self.data.width, self.data.height):
            raise ValueError(
                f"model size {self.model.width}x{self.model.height} differs from data size "
                f"{self.data.width}x{self.data.height}: the network trains at the data resolution "
                "(set both, or use --size WxH)"
            )
        if self.model.num_scales < self.loss.num_scales:
            raise ValueError(
                f"loss.num_scales = {self.loss.num_scales} needs model.num_scales >= it, got {self.model.num_scales}"
            )
        if self.log.val_max_depth <= self.log.val_min_depth:
            raise ValueError("log.val_max_depth must be larger than log.val_min_depth")

    @property
    def needs_pseudo_depth(self) -> bool:
        from training.objective import active_terms

        active = active_terms(self.loss)
        return any(active[t] for t in ("normal", "ranking", "relative_normal"))


# Keys that may change when a run is resumed: they do not change what is computed, only how long,
# where and how it is observed. Anything else differing from the checkpoint's config is an error.
RESUMABLE_CHANGES = (
    "out_dir",
    "optim.iterations",
    "optim.device",
    "optim.threads",
    "optim.channels_last",
    "optim.log_every",
    "optim.val_every",
    "optim.val_batches",
    "optim.checkpoint_every",
    "optim.keep_last",
    "data.num_workers",
    "data.cache_dir",
    "log.progress",
    "log.rerun",
)


def resolve_config(config_file: str | None = None, overrides: dict[str, Any] | None = None,
                   base: dict | None = None) -> TrainConfig:
    """Defaults (or ``base``, a saved config dict) <- ``config_file`` <- dotted ``overrides``."""
    if base is not None:
        cfg = config_from_dict(TrainConfig, base, where="checkpoint training_config")
    elif config_file:
        cfg = load_config(TrainConfig, config_file)
    else:
        cfg = TrainConfig()
    if overrides:
        cfg = apply_overrides(cfg, _expand(cfg, overrides))
    return cfg


def _expand(cfg: TrainConfig, overrides: dict[str, Any]) -> dict[str, Any]:
    """``size`` is a convenience key setting model and data resolution together."""
    out = {}
    for key, value in overrides.items():
        if key == "size":
            w, h = value
            out.update({"model.width": w, "model.height": h, "data.width": w, "data.height": h})
        elif key == "seed":
            out.update({"optim.seed": value, "data.seed": value})
        else:
            out[key] = value
    return out


def changed_keys(old: TrainConfig, new: TrainConfig) -> list[tuple[str, Any, Any]]:
    """Dotted keys whose values differ between two configs, as (key, old, new)."""
    out: list[tuple[str, Any, Any]] = []

    def walk(a, b, prefix):
        if isinstance(a, dict) and isinstance(b, dict):
            for k in sorted(set(a) | set(b)):
                walk(a.get(k), b.get(k), f"{prefix}{k}.")
        elif a != b:
            out.append((prefix[:-1], a, b))

    walk(config_to_dict(old), config_to_dict(new), "")
    return out


def check_resume_compatible(saved: TrainConfig, requested: TrainConfig) -> None:
    """Raise ValueError listing the changes an exact resume cannot honour."""
    bad = [(k, a, b) for k, a, b in changed_keys(saved, requested) if k not in RESUMABLE_CHANGES]
    if bad:
        listed = "; ".join(f"{k}: {a!r} -> {b!r}" for k, a, b in bad[:6])
        raise ValueError(
            f"--resume continues the saved run exactly, but the requested config changes {len(bad)} key(s): "
            f"{listed} (only {', '.join(RESUMABLE_CHANGES)} may change; start a new --out to train differently)"
        )
