"""Workflows that tie the libraries together (``vo`` never imports ``training``; this module may).

Monocular out of the box: ``scvo run VIDEO`` with no ``--checkpoint`` adapts a model to the video
itself (``training.adapt``: self-supervised training on its own frames for a time budget, warm-
started from the compact model that ships in ``depth/weights``), then runs the VO with it::

    from scvo.workflows import run_monocular
    adapted, result = run_monocular("lady-running.mp4", "runs/lady", sequence_options={"fov_deg": 60})

The adapted model stays in ``OUT/adapt/model.ckpt``; running again on the same OUT reuses it (or
resumes an interrupted adaptation). ``minutes=0`` skips adaptation and runs the shipped model as is.
"""

from __future__ import annotations

from pathlib import Path

ADAPT_SUBDIR = "adapt"


def needs_model(cfg, has_depth: bool) -> bool:
    """True when ``cfg`` (a ``vo.VOConfig``) runs monocular (net depth asked for, or no sensor depth
    to fall back on) and names no checkpoint: the case adaptation fills."""
    if cfg.net.checkpoint is not None:
        return False
    return cfg.depth == "net" or (cfg.depth == "auto" and not has_depth)


def adapt_for_run(sequence, out_dir, cfg, *, minutes: float | None = None, sequence_options: dict | None = None,
                  size_given: bool = False, progress: bool = True, adapt_cfg=None, log=print):
    """Adapt a model to ``sequence`` in ``out_dir/adapt`` and return ``cfg`` (a ``vo.VOConfig``)
    with ``net.checkpoint`` set to it and, unless ``size_given``, ``size`` set to the model's
    training size (``size_given``: the adaptation trains at ``cfg.size``, multiples of 32). ``minutes`` overrides ``adapt_cfg.minutes``; 0 uses the warm start (the shipped
    model by default) without training. Returns (cfg, AdaptResult | None)."""
    import dataclasses

    from depth.checkpoint import load_checkpoint
    from training.adapt import AdaptConfig, adapt, resolve_warm_start

    acfg = adapt_cfg or AdaptConfig()
    opts = {k: v for k, v in (sequence_options or {}).items() if k != "size"}  # training resizes itself
    if "K" in opts and hasattr(opts["K"], "tolist"):
        opts["K"] = opts["K"].tolist()
    if minutes is not None and minutes <= 0:
        model, result = resolve_warm_start(acfg.warm_start), None
        if not model:
            raise ValueError("no adaptation (0 minutes) and no warm start: nothing to run the VO with")
        log(f"monocular: no --checkpoint; running the model {model} as is (no adaptation)")
    else:
        changes = {"sequence_options": {**acfg.sequence_options, **opts},
                   # --size: the model is adapted at the size the VO will run at (else the warm start's)
                   **({"size": tuple(cfg.size)} if size_given and acfg.size is None else {}),
                   # the run's rule (--guess-intrinsics) is the adaptation's
                   "accept_guessed_intrinsics": acfg.accept_guessed_intrinsics or bool(cfg.accept_guessed_intrinsics)}
        if minutes is not None:
            changes["minutes"] = float(minutes)
        acfg = dataclasses.replace(acfg, **changes)
        where = Path(out_dir) / ADAPT_SUBDIR
        log(f"monocular: no --checkpoint; adapting a model to {sequence} for {acfg.minutes:g} min of training "
            f"(warm start: {acfg.warm_start}) in {where}")
        result = adapt(sequence, where, acfg, progress=progress)
        model = str(result.model_path)
        done = "reused the finished adaptation" if result.reused else f"adapted in {result.wall_s:.0f} s"
        log(f"monocular: {done}: {result.iterations} iterations, {result.train_s:.0f} s of training, "
            f"frame skip {result.frame_skip} -> {model}")
    mc = load_checkpoint(model, build=False).model_config
    changes = {"net": dataclasses.replace(cfg.net, checkpoint=model)}
    if not size_given:
        changes["size"] = (mc.width, mc.height)
        log(f"monocular: running at the model's training size {mc.width}x{mc.height} (--size WxH to change)")
    return dataclasses.replace(cfg, **changes), result


def prepare_monocular(sequence, out_dir, cfg, has_depth: bool, *, minutes: float | None = None,
                      sequence_options: dict | None = None, size_given: bool = False, progress: bool = True,
                      adapt_cfg=None, overwrite: bool | None = None, log=print):
    """What ``scvo run`` does before a monocular VO run: without a checkpoint, adapt one
    (``adapt_for_run``); with one, run at its training size unless ``size_given``. Returns
    (cfg, AdaptResult | None, changed) — ``changed``: the sequence must be reopened (size or mode).
    RGB-D runs (sensor depth) come back unchanged. ``overwrite`` (not None): refuse an ``out_dir``
    holding an earlier run's outputs *before* adapting (``vo.outputs.check_out_dir``)."""
    import dataclasses

    if needs_model(cfg, has_depth):
        if overwrite is not None:
            from vo.outputs import check_out_dir

            check_out_dir(out_dir, overwrite)
        cfg, adapted = adapt_for_run(sequence, out_dir, cfg, minutes=minutes, sequence_options=sequence_options,
                                     size_given=size_given, progress=progress, adapt_cfg=adapt_cfg, log=log)
        return cfg, adapted, True
    monocular = cfg.depth == "net" or (cfg.depth == "auto" and cfg.net.checkpoint is not None)
    if not monocular or size_given:
        return cfg, None, False
    from depth.checkpoint import load_checkpoint

    mc = load_checkpoint(cfg.net.checkpoint, build=False).model_config
    if tuple(cfg.size) == (mc.width, mc.height):
        return cfg, None, False
    log(f"monocular: running at the checkpoint's training size {mc.width}x{mc.height} (--size WxH to change)")
    return dataclasses.replace(cfg, size=(mc.width, mc.height)), None, True


def run_monocular(sequence, out_dir, vo_cfg=None, *, minutes: float | None = None, sequence_options: dict | None = None,
                  adapt_cfg=None, progress: bool = True, rerun=("off", None)):
    """Adapt (as ``adapt_for_run``) and run the VO on ``sequence`` into ``out_dir``; returns
    (AdaptResult | None, VOResult)."""
    from sequences import open_sequence
    from vo import VOConfig, run_vo

    cfg = vo_cfg or VOConfig()
    if cfg.net.checkpoint is None:
        cfg, adapted = adapt_for_run(sequence, out_dir, cfg, minutes=minutes, sequence_options=sequence_options,
                                     size_given=False, progress=progress, adapt_cfg=adapt_cfg)
    else:
        adapted = None
    opts = dict(sequence_options or {})
    opts["size"] = tuple(cfg.size)
    opts.setdefault("load_depth", False)
    seq = open_sequence(sequence, **opts)
    cfg = cfg.resolve(seq.has_depth, str(sequence))
    return adapted, run_vo(seq, cfg, out_dir, progress=progress, rerun=rerun)
