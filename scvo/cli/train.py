"""Train DepthNet + PoseNet self-supervised on sequences (SC-DepthV3, or the SC-Depth V1 baseline).

Config: the defaults of training.config.TrainConfig <- --config FILE.yaml <- the flags below <-
--set KEY=VALUE (any dotted key, e.g. --set loss.geometry_weight=0.1 --set data.augment.hflip_prob=0).
OUT gets config.yaml (the resolved config), metrics.csv, last.ckpt (every --checkpoint-every
iterations and at the end), best.ckpt (best validation) — checkpoints that depth.load_checkpoint,
scvo eval-depth and scvo run accept. --resume continues OUT/last.ckpt exactly (same iteration,
optimiser, RNG); only the run length, logging and device flags may change then.

V3 needs pseudo-depth: --pseudo-depth synthetic (scvo synth data), folder:PATH, torchscript:FILE
or onnx:FILE (see scvo pseudo-depth); --compute-pseudo-depth runs the teacher for missing frames.

Several GPUs or machines: torchrun --nproc_per_node N -m scvo train ... (DistributedDataParallel;
--batch-size is per process; rank 0 writes checkpoints and logs).

Exit codes: 0 done, 2 a usage or data error, 3 the loss or gradients became NaN/Inf (last.ckpt
keeps the last good weights).

Size presets (--preset NAME, or --set data.preset=NAME): kitti 832x256, ddad 640x384,
nyu / tum / bonn 320x256, cpu-small 160x128, cpu-tiny 96x64.

Examples:
  scvo train --data data/synth_a data/synth_b --out runs/v3 --size 160x128 --iterations 3000 --pseudo-depth synthetic --val-split range
  scvo train --data ../shared/data/kitti07_0-159 --out runs/kitti --mode v1 --preset kitti
  scvo train --out runs/v3 --resume --iterations 6000
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAME = "train"
HELP = "train the depth and pose networks (SC-DepthV3 / V1) on sequences; resumable, DDP-ready"

# flag -> dotted config key; each is applied only when given (the config's defaults otherwise)
_FLAG_KEYS = {
    "mode": "loss.mode",
    "iterations": "optim.iterations",
    "batch_size": "optim.batch_size",
    "device": "optim.device",
    "lr": "optim.lr",
    "threads": "optim.threads",
    "val_every": "optim.val_every",
    "checkpoint_every": "optim.checkpoint_every",
    "log_every": "optim.log_every",
    "frame_skip": "data.frame_skip",
    "workers": "data.num_workers",
    "val_split": "data.val_split",
    "val_fraction": "data.val_fraction",
    "cache_dir": "data.cache_dir",
    "pseudo_depth": "data.pseudo_depth.teacher",
    "imagenet_encoder": "init.imagenet_encoder",
    "init_checkpoint": "init.checkpoint",
}
# ablation switches -> LossConfig (paper's DDAD ablation table)
_ABLATIONS = {
    "no_drr": ("loss.drr", False),
    "no_lsr": ("loss.lsr", False),
    "smoothness_instead_of_normal": ("loss.lsr_smoothness_instead_of_normal", True),
    "random_sampling": ("loss.drr_random_sampling", True),
    "old_ranking_loss": ("loss.old_ranking_loss", True),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", nargs="+", metavar="SEQ", help="training sequence(s) (required unless in --config)")
    parser.add_argument("--out", required=True, metavar="DIR", help="run folder: checkpoints, config.yaml, metrics.csv")
    parser.add_argument("--config", metavar="FILE.yaml", help="a TrainConfig YAML (e.g. a previous OUT/config.yaml)")
    parser.add_argument("--mode", choices=("v3", "v1"), help="SC-DepthV3 (default) or the SC-Depth V1 baseline")
    parser.add_argument("--iterations", type=int, metavar="N", help="optimiser steps (default 100000)")
    parser.add_argument("--size", metavar="WxH", help="training resolution, multiples of 32 (default 320x256)")
    parser.add_argument("--preset", metavar="NAME",
                        help="a size preset instead of --size: kitti, ddad, nyu, tum, bonn, cpu-small, cpu-tiny")
    parser.add_argument("--batch-size", type=int, metavar="B", help="snippets per step and process (default 4)")
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"), help="default auto (CUDA when available)")
    parser.add_argument("--resume", action="store_true", help="continue OUT/last.ckpt exactly")
    parser.add_argument("--seed", type=int, metavar="S", help="seed of init, data order, augmentation, sampling")
    parser.add_argument("--lr", type=float, metavar="LR", help="Adam learning rate (default 1e-4)")
    parser.add_argument("--frame-skip", type=int, metavar="K", help="references are t-K and t+K (default 1)")
    parser.add_argument("--workers", type=int, metavar="N", help="data loader workers (default 2)")
    parser.add_argument("--threads", type=int, metavar="N", help="torch threads (default: torch's)")
    parser.add_argument("--val-split", choices=("none", "range", "sequence"),
                        help="validation: none, the last fraction of each sequence, or held-out sequences")
    parser.add_argument("--val-fraction", type=float, metavar="F", help="share held out for validation (default 0.1)")
    parser.add_argument("--val-every", type=int, metavar="N", help="iterations between validations (default 1000)")
    parser.add_argument("--checkpoint-every", type=int, metavar="N", help="iterations between last.ckpt writes")
    parser.add_argument("--log-every", type=int, metavar="N", help="iterations per metrics.csv row (default 10)")
    parser.add_argument("--cache-dir", metavar="DIR", help="decoded-frame cache (default $SCVO_CACHE_DIR or ~/.cache/scvo)")
    parser.add_argument("--pseudo-depth", metavar="SPEC", help="teacher: synthetic | folder:PATH | torchscript:FILE | onnx:FILE")
    parser.add_argument("--compute-pseudo-depth", action="store_true", help="run the teacher for frames without pseudo-depth")
    parser.add_argument("--guess-intrinsics", action="store_true",
                        help="accept a field-of-view guess of K for sequences that state none (as scvo run)")
    parser.add_argument("--imagenet-encoder", metavar="FILE", help="torchvision-format ResNet state dict for both encoders")
    parser.add_argument("--init-checkpoint", metavar="CKPT", help="start from a checkpoint's weights (new optimiser)")
    parser.add_argument("--rerun", nargs="+", metavar="save FILE|off",
                        help="record a validation sample (image, depth, GT, M_s) and the losses to an .rrd file")
    g = parser.add_argument_group("ablations (V3 mode; the paper's DDAD ablation table)")
    g.add_argument("--no-drr", action="store_true", help="no dynamic region refinement (no ranking loss)")
    g.add_argument("--no-lsr", action="store_true", help="no local structure refinement (no L_N, no L_ERN)")
    g.add_argument("--smoothness-instead-of-normal", action="store_true", help="LSR with edge-aware smoothness instead of L_N")
    g.add_argument("--random-sampling", action="store_true", help="DRR with random instead of dynamic-focused pairs")
    g.add_argument("--old-ranking-loss", action="store_true", help="DRR with the old ranking loss (tau 0.03, squared ties)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="any config key (dotted), value in YAML syntax; repeatable")
    parser.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _rerun_path(values) -> str | None:
    if values is None:
        return None
    if values == ["off"]:
        return ""
    from scvo.cli._common import check_output_file

    if len(values) == 2 and values[0] == "save":
        return str(check_output_file(values[1], "--rerun save"))
    if len(values) == 1 and values[0].endswith(".rrd"):
        return str(check_output_file(values[0], "--rerun"))
    raise ValueError(f"--rerun: expected 'save FILE.rrd' or 'off', got {' '.join(values)!r}")


# restated so that building the parser imports nothing; a test checks them against training.data.config
_PRESETS = ("kitti", "ddad", "nyu", "tum", "bonn", "cpu-small", "cpu-tiny")
_PRESET_KEYS = ("preset", "data.preset")  # --set aliases of --preset (the README's form)


def _preset(name, option: str) -> tuple[int, int]:
    from scvo.cli._common import OptionError

    if not isinstance(name, str) or name.lower() not in _PRESETS:
        raise OptionError(f"{option}: unknown size preset {name!r} (known: {', '.join(_PRESETS)})")
    from training.data.config import preset_size

    return preset_size(name)


def overrides_from_args(args: argparse.Namespace) -> dict:
    """The dotted config keys the command line sets (only those given)."""
    from scvo.cli._common import OptionError, parse_set_items, parse_size

    out: dict = {}
    if args.data:
        out["data.sequences"] = list(args.data)
    out["out_dir"] = args.out
    if args.size and getattr(args, "preset", None):
        raise OptionError("--size and --preset both set the resolution; give one")
    if args.size:
        out["size"] = parse_size(args.size)
    if getattr(args, "preset", None):
        out["size"] = _preset(args.preset, "--preset")
    if args.seed is not None:
        out["seed"] = args.seed
    for attr, key in _FLAG_KEYS.items():
        value = getattr(args, attr, None)
        if value is not None:
            out[key] = value
    if args.compute_pseudo_depth:
        out["data.pseudo_depth.compute_missing"] = True
    if args.guess_intrinsics:
        out["data.accept_guessed_intrinsics"] = True
    if args.quiet:
        out["log.progress"] = False
    rerun = _rerun_path(args.rerun)
    if rerun is not None:
        out["log.rerun"] = rerun
    for attr, (key, value) in _ABLATIONS.items():
        if getattr(args, attr):
            out[key] = value
    for key, value in parse_set_items(args.set).items():
        if key in _PRESET_KEYS:
            out["size"] = _preset(value, f"--set {key}")
        else:
            out[key] = value
    return out


def resolve(args: argparse.Namespace):
    """(TrainConfig, resume?) from the command line."""
    from pathlib import Path

    from depth.checkpoint import load_checkpoint
    from training.checkpointing import LAST
    from training.config import resolve_config

    overrides = overrides_from_args(args)
    if args.resume:
        if args.config:
            raise ValueError("--resume takes the run's own config from OUT/last.ckpt; drop --config "
                             "(give only the flags that may change, e.g. --iterations)")
        last = Path(args.out) / LAST
        if not last.exists():
            raise ValueError(f"--resume: {last} not found")
        saved = load_checkpoint(last, build=False).training_config or {}
        return resolve_config(base=saved, overrides=overrides), True
    cfg = resolve_config(args.config, overrides)
    if not cfg.data.sequences:
        raise ValueError("no training data: give --data SEQ [SEQ ...] (or data.sequences in --config)")
    return cfg, False


def _check_paths(args: argparse.Namespace) -> None:
    """Missing inputs as one line before torch is imported (that takes seconds)."""
    from scvo.cli._common import require_checkpoint_path, require_sequence_path

    for seq in args.data or []:
        require_sequence_path(seq)
    for ckpt in (args.init_checkpoint,):
        if ckpt:
            require_checkpoint_path(ckpt)
    if args.imagenet_encoder and not Path(args.imagenet_encoder).is_file():
        from scvo.cli._common import OptionError

        raise OptionError(f"--imagenet-encoder {args.imagenet_encoder}: file not found")


def _remove_if_no_checkpoint(out_dir: Path, created: bool) -> None:
    """A run that failed before its first checkpoint leaves no folder behind (only one it created
    itself: a folder that existed before is never removed)."""
    import shutil

    if created and out_dir.is_dir() and not any(out_dir.glob("*.ckpt")):
        shutil.rmtree(out_dir, ignore_errors=True)


def run(args: argparse.Namespace) -> int:
    import os

    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch loads libgomp (see scvo depth)
    overrides_from_args(args)  # option errors (sizes, --set, --rerun) first, before anything heavy
    if not args.print_config:  # printing a config needs none of its files
        _check_paths(args)
    cfg, resume = resolve(args)
    if args.print_config:
        import yaml

        from scvo_base.config import config_to_dict

        print(yaml.safe_dump(config_to_dict(cfg), sort_keys=False), end="")
        return 0

    if cfg.needs_pseudo_depth and not cfg.data.pseudo_depth.teacher:
        from scvo.cli import CliError

        raise CliError(f"--mode {cfg.loss.mode} needs pseudo-depth: name a teacher with --pseudo-depth SPEC "
                       "(synthetic | folder:PATH | torchscript:FILE | onnx:FILE, see scvo pseudo-depth), or "
                       "use --mode v1 (no teacher)")

    from training.distributed import shutdown_distributed
    from training.trainer import EXIT_DIVERGED, NonFiniteLossError, Trainer

    out_dir = Path(cfg.out_dir)
    created = not out_dir.exists()
    try:
        trainer = Trainer(cfg, resume=resume)
        result = trainer.fit()
    except NonFiniteLossError as exc:
        print(f"scvo: error: {exc}", file=sys.stderr)
        return EXIT_DIVERGED
    except BaseException:
        _remove_if_no_checkpoint(out_dir, created)
        raise
    finally:
        shutdown_distributed()
    if trainer.is_main:
        if result.best_value is not None:
            best = (f"; best validation {result.best_value:.4g} at iteration {result.best_iteration} -> "
                    f"{result.out_dir / 'best.ckpt'}")
        elif cfg.data.val_split == "none":
            best = "; no best.ckpt (no validation split: --val-split range gives one); use last.ckpt"
        else:
            best = ""
        print(f"trained {cfg.loss.mode} to iteration {result.iterations} in {result.wall_s:.1f} s: "
              f"{result.out_dir / 'last.ckpt'}{best}")
    return 0
