"""Adaptation: self-supervised training of DepthNet + PoseNet on the sequence itself, for a time budget.

``adapt(SEQ, OUT)`` trains on SEQ's own frames (three-frame snippets, the usual augmentation) with
the SC-Depth V1 losses — photometric weighted by the self-discovered mask M_s, auto-masking,
per-pixel minimum reprojection, geometry consistency, edge-aware smoothness — or with the full
SC-DepthV3 objective when a teacher (``AdaptConfig.teacher``, a pseudo-depth spec) is given. It
starts from a warm start (by default the compact model that ships in ``depth/weights``) and stops
after ``minutes`` of training time, then writes ``OUT/model.ckpt`` (weights only, float16) that
``scvo run --checkpoint`` and ``depth.DepthPredictor`` read.

OUT is a normal training run folder (``config.yaml``, ``metrics.csv``, ``last.ckpt`` with the
optimiser for resuming) plus ``adapt.yaml`` (this config) and ``model.ckpt``. Calling ``adapt``
again on the same OUT resumes: training time already spent counts against the budget (kept in
last.ckpt), so an interrupted adaptation continues where it stopped and a finished one is reused
as is (a larger ``minutes`` trains on).

Ground truth is never read: depth GT and mover masks are not even loaded.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

ADAPT_CONFIG_NAME = "adapt.yaml"
# "a 65-500 frame video finishes adaptation in <= 10 minutes on 2 CPU cores": 8 minutes of training
# plus the set-up (decoding, caching, motion filter: ~10-40 s for 500 frames) and the final writes
DEFAULT_MINUTES = 8.0


@dataclass
class AdaptConfig:
    """How to adapt a model to one sequence (one source of defaults for ``scvo adapt`` / ``scvo run``)."""

    minutes: float = DEFAULT_MINUTES  # training-time budget; resumed runs count the time already spent
    warm_start: str = "default"  # "default" = the shipped model, "none" = random init, or a checkpoint path
    # (W, H) training size; None: the warm start's pixel count (160x128 shipped) at the sequence's
    # aspect ratio (``aspect_matched_size``: KITTI's 1241x376 -> 320x96, 854x480 -> 224x128,
    # 640x480 -> 160x128)
    size: tuple[int, int] | None = None
    mode: Literal["auto", "v1", "v3"] = "auto"  # auto: v3 when a teacher is given, else v1
    teacher: str = ""  # pseudo-depth spec for V3 (synthetic | folder:PATH | torchscript:FILE | onnx:FILE)
    batch_size: int = 4
    lr: float = 1e-4
    # references t - k, t + k; 0: k from the video's motion (``auto_frame_skip``: adjacent pairs move
    # target_motion_px, k <= max_frame_skip). Measured on 7-Scenes (8 min from the shipped model, same
    # machine): auto (k = 3) AbsRel 0.375 / ATE 17.8 cm vs k = 1 0.368 / 16.0 cm, so 1 stays the default.
    frame_skip: int = 1
    target_motion_px: float = 3.0
    max_frame_skip: int = 8
    threads: int = 0  # torch threads; 0 = torch's default (all cores)
    device: Literal["auto", "cpu", "cuda"] = "auto"
    workers: int = 1  # data-loader worker processes
    seed: int = 0
    checkpoint_every: int = 25  # iterations between last.ckpt writes (what an interruption can lose)
    sequence_options: dict[str, Any] = field(default_factory=dict)  # for sequences.open_sequence (K, fps, ...)
    accept_guessed_intrinsics: bool = False  # a sequence without stated K is refused unless True (--guess-intrinsics)
    train_set: dict[str, Any] = field(default_factory=dict)  # dotted TrainConfig keys set last (scvo adapt --set)

    def __post_init__(self):
        if not self.minutes > 0:
            raise ValueError(f"adaptation minutes must be > 0, got {self.minutes}")
        if self.mode not in ("auto", "v1", "v3"):
            raise ValueError(f"adaptation mode must be auto, v1 or v3, got {self.mode!r}")
        if self.mode == "v3" and not self.teacher:
            raise ValueError("adaptation mode v3 needs a teacher (--pseudo-depth SPEC); use mode v1 (or auto) without one")
        if self.size is not None:
            self.size = (int(self.size[0]), int(self.size[1]))
        if self.frame_skip < 0 or self.max_frame_skip < 1 or not self.target_motion_px > 0:
            raise ValueError(f"adaptation: need frame_skip >= 0 (0: auto), max_frame_skip >= 1 and target_motion_px > 0, got "
                             f"{self.frame_skip}, {self.max_frame_skip}, {self.target_motion_px}")

    @property
    def resolved_mode(self) -> str:
        return self.mode if self.mode != "auto" else ("v3" if self.teacher else "v1")


@dataclass
class AdaptResult:
    out_dir: Path
    model_path: Path  # OUT/model.ckpt (inference weights)
    iterations: int  # optimiser steps in total (this call and earlier ones)
    train_s: float  # training time in total
    wall_s: float  # this call, set-up included
    resumed: bool  # continued an earlier adaptation in OUT
    reused: bool  # the budget was already spent: nothing trained, the existing model returned
    warm_start: str  # the checkpoint it started from ("" = random init)
    mode: str
    history: list[dict] = field(default_factory=list)
    frame_skip: int = 0  # the references' distance it trained with (chosen from the motion when cfg.frame_skip is 0)


def resolve_warm_start(spec: str) -> str:
    """A checkpoint path for ``AdaptConfig.warm_start`` ("" for random init)."""
    if spec in ("", "none"):
        return ""
    if spec == "default":
        from depth.checkpoint import default_model_path

        return str(default_model_path())
    if not Path(spec).is_file():
        raise ValueError(f"{spec}: warm-start checkpoint not found")
    return spec


def aspect_matched_size(native: tuple[int, int], pixels: int, multiple: int = 32) -> tuple[int, int]:
    """The (W, H), multiples of ``multiple``, closest to ``pixels`` pixels at the aspect ratio of
    ``native`` (closeness: |log pixel ratio| + 2 |log aspect ratio|: a distorted aspect costs the
    geometry more than a few pixels more or less). A squashed video (KITTI's 3.3:1 at 160x128)
    loses the horizontal parallax the essential matrix needs."""
    w0, h0 = (float(v) for v in native)
    if not (w0 > 0 and h0 > 0 and pixels > 0):
        raise ValueError(f"aspect_matched_size: need a positive size and pixel count, got {native}, {pixels}")
    aspect = w0 / h0
    best = None
    for h in range(multiple, 64 * multiple + 1, multiple):
        w = max(multiple, int(round(h * aspect / multiple)) * multiple)
        cost = abs(math.log(w * h / pixels)) + 2.0 * abs(math.log((w / h) / aspect))
        if best is None or cost < best[0] - 1e-12:
            best = (cost, (w, h))
    return best[1]


def _native_size(sequence, options: dict) -> tuple[int, int]:
    import warnings

    from sequences import open_sequence

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # guesses are announced when training opens it
        return tuple(open_sequence(sequence, **{**options, "load_depth": False}).size)


def auto_frame_skip(sequence: str, cfg: AdaptConfig, train_size: tuple[int, int]) -> tuple[int, float]:
    """(frame skip, median motion of adjacent frames in training pixels) for ``AdaptConfig.frame_skip`` 0
    (``training.data.motion.frame_skip_for_motion`` on the sequence's own frames; nothing else is read)."""
    import warnings

    from sequences import open_sequence
    from training.data.motion import frame_skip_for_motion

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # guesses are announced when training opens it
        seq = open_sequence(sequence, **{**cfg.sequence_options, "load_depth": False})

    class _Images:
        def __len__(self):
            return len(seq)

        def __getitem__(self, i):
            return seq[i].image

    return frame_skip_for_motion(_Images(), train_size, cfg.target_motion_px, cfg.max_frame_skip)


def train_config(sequence: str, out_dir: str | Path, cfg: AdaptConfig):
    """The ``TrainConfig`` an adaptation runs (the trainer's defaults where adaptation has no say)."""
    from depth.checkpoint import load_checkpoint
    from scvo_base.config import config_to_dict
    from training.config import resolve_config

    warm = resolve_warm_start(cfg.warm_start)
    overrides: dict[str, Any] = {}
    size = cfg.size
    if warm:
        model = config_to_dict(load_checkpoint(warm, build=False).model_config)
        overrides.update({f"model.{k}": v for k, v in model.items() if k not in ("width", "height")})
        size = size or aspect_matched_size(_native_size(sequence, cfg.sequence_options), model["width"] * model["height"])
        overrides["init.checkpoint"] = warm
    if size is not None:
        overrides["size"] = tuple(size)
    frame_skip = cfg.frame_skip
    if frame_skip == 0:
        from training.config import TrainConfig

        d = TrainConfig().data
        frame_skip, _ = auto_frame_skip(sequence, cfg, tuple(size) if size is not None else (d.width, d.height))
    overrides.update({
        "out_dir": str(out_dir),
        "data.sequences": [{"path": str(sequence), "options": dict(cfg.sequence_options)}],
        "data.val_split": "none",
        "data.load_depth_gt": False,  # adaptation never looks at ground truth
        "data.load_masks": False,
        "data.accept_guessed_intrinsics": cfg.accept_guessed_intrinsics,
        "data.frame_skip": frame_skip,
        "data.num_workers": cfg.workers,
        "loss.mode": cfg.resolved_mode,
        "optim.iterations": 10**9,  # the time budget stops it
        "optim.batch_size": cfg.batch_size,
        "optim.lr": cfg.lr,
        "optim.threads": cfg.threads,
        "optim.device": cfg.device,
        "optim.val_every": 0,
        "optim.checkpoint_every": cfg.checkpoint_every,
        "seed": cfg.seed,
    })
    if cfg.teacher:
        overrides["data.pseudo_depth.teacher"] = cfg.teacher
        overrides["data.pseudo_depth.compute_missing"] = True  # the teacher runs once per frame, cached in OUT
        overrides["data.pseudo_depth.cache_dir"] = str(Path(out_dir) / "pseudo_depth_cache")
    overrides.update(cfg.train_set)
    return resolve_config(overrides=overrides)


def adapt(sequence: str | Path, out_dir: str | Path, cfg: AdaptConfig | None = None, *,
          progress: bool = True) -> AdaptResult:
    """Adapt a model to ``sequence`` in ``out_dir`` (see the module docstring); resumes an earlier
    adaptation in ``out_dir``. Returns where the model is and what was trained."""
    from depth.checkpoint import INFERENCE_NAME, load_checkpoint
    from scvo_base.config import load_config, save_config
    from training.checkpointing import LAST
    from training.distributed import shutdown_distributed
    from training.trainer import Trainer

    t0 = time.perf_counter()
    cfg = cfg or AdaptConfig()
    out_dir = Path(out_dir)
    model_path = out_dir / INFERENCE_NAME
    last = out_dir / LAST
    resumed = last.exists()
    if resumed:
        saved_file = out_dir / ADAPT_CONFIG_NAME
        if saved_file.exists():
            saved = load_config(AdaptConfig, saved_file)
            ignore = ("minutes", "threads", "device", "workers", "checkpoint_every")
            diff = [f.name for f in dataclasses.fields(AdaptConfig) if f.name not in ignore
                    and getattr(saved, f.name) != getattr(cfg, f.name)]
            if diff:
                raise ValueError(f"{out_dir} holds an adaptation with other settings ({', '.join(diff)} differ, see "
                                 f"{saved_file}); use a new --out, or the same settings to resume it")
        saved_cfg = load_checkpoint(last, build=False)
        seqs = [s.get("path") if isinstance(s, dict) else s
                for s in ((saved_cfg.training_config or {}).get("data", {}).get("sequences") or [])]
        if seqs != [str(sequence)]:
            raise ValueError(f"{out_dir} holds an adaptation to {', '.join(map(str, seqs)) or 'another sequence'}, "
                             f"not {sequence}; use a new --out")
        extra = saved_cfg.extra or {}
        if float(extra.get("elapsed_s", 0.0)) >= cfg.minutes * 60 and model_path.exists():
            return AdaptResult(out_dir, model_path, int(extra.get("iteration", 0)), float(extra.get("elapsed_s", 0.0)),
                               time.perf_counter() - t0, True, True,
                               str((saved_cfg.training_config or {}).get("init", {}).get("checkpoint", "")),
                               str((saved_cfg.training_config or {}).get("loss", {}).get("mode", "")),
                               frame_skip=int((saved_cfg.training_config or {}).get("data", {}).get("frame_skip", 0)))
        from training.config import resolve_config

        tcfg = resolve_config(base=saved_cfg.training_config or {}, overrides={
            "optim.threads": cfg.threads, "optim.device": cfg.device, "data.num_workers": cfg.workers,
            "log.progress": progress})
    else:
        tcfg = train_config(str(sequence), out_dir, cfg)
        tcfg.log.progress = progress
    created = not out_dir.exists()
    try:
        trainer = Trainer(tcfg, resume=resumed)
        if not resumed:
            save_config(cfg, out_dir / ADAPT_CONFIG_NAME)
        trainer.inference_metadata = {"adapted_to": str(sequence), "warm_start": tcfg.init.checkpoint,
                                      "size": [tcfg.data.width, tcfg.data.height]}
        result = trainer.fit(time_budget_s=cfg.minutes * 60)  # writes OUT/model.ckpt at the end
    except BaseException as exc:
        if created and out_dir.exists() and not (out_dir / LAST).exists():
            import shutil

            shutil.rmtree(out_dir, ignore_errors=True)  # a failed first start leaves no empty folder
        if isinstance(exc, ValueError) and "snippets" in str(exc) and "batch" in str(exc):
            raise ValueError(f"{sequence}: too few moving frames to adapt to ({exc}); a smaller batch (--batch-size), "
                             "the shipped model as is (scvo run --adapt-minutes 0) or --checkpoint CKPT") from None
        raise
    finally:
        shutdown_distributed()
    return AdaptResult(out_dir, model_path, result.iterations, result.wall_s, time.perf_counter() - t0, resumed,
                       False, tcfg.init.checkpoint, tcfg.loss.mode, result.history, tcfg.data.frame_skip)
