"""One checkpoint file holding DepthNet, PoseNet and everything needed to rebuild and trust them.

Layout (a ``torch.save`` dict of tensors and plain Python types only, so it loads with
``torch.load(weights_only=True)`` and no pickled code ever runs)::

    format:           "scvo-checkpoint"
    format_version:   int (FORMAT_VERSION; a newer file is refused with a clear error)
    scvo_version:     str, the package version that wrote it
    model_config:     dict of depth.config.ModelConfig (resolution, depth range, encoder depth, ...)
    training_config:  dict or None (the trainer's config, as written by the trainer)
    metadata:         dict: created (ISO time), torch_version, plus what the caller adds
                      (training data, iteration, ...)
    depth_net:        DepthNet state dict
    pose_net:         PoseNet state dict
    extra:            dict or None: resume state written by the trainer (optimizer state dict, RNG
                      states as tensors, iteration, ...)

Files are written atomically (temporary file in the same folder, fsync, os.replace), so a crash
mid-write never leaves a half checkpoint under the final name.
"""

from __future__ import annotations

import datetime as _dt
import os
import pickle
import zipfile
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from depth.config import ModelConfig
from scvo_base.config import config_from_dict, config_to_dict
from depth.depth_net import DepthNet
from depth.errors import CheckpointError
from depth.pose_net import PoseNet

FORMAT_NAME = "scvo-checkpoint"
FORMAT_VERSION = 1
_PLAIN = (str, int, float, bool, type(None))


def _scvo_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("scvo")
    except PackageNotFoundError:  # a source tree that was never installed
        return "0.0.0+unknown"


def _check_plain(value: Any, where: str) -> None:
    """Only what ``torch.load(weights_only=True)`` accepts without allow-listing anything. Types are
    checked exactly: subclasses (numpy.float64, torch's TorchVersion str) pickle as their own class."""
    if isinstance(value, torch.Tensor) or type(value) in _PLAIN:
        return
    if type(value) in (dict, OrderedDict):
        for k, v in value.items():
            if type(k) not in (str, int):
                raise TypeError(f"{where}: key {k!r} of type {type(k).__name__} (use str or int keys)")
            _check_plain(v, f"{where}.{k}")
        return
    if type(value) in (list, tuple):
        for i, v in enumerate(value):
            _check_plain(v, f"{where}[{i}]")
        return
    raise TypeError(
        f"{where}: {type(value).__name__} cannot go into a checkpoint (only tensors, dict, list, tuple, "
        "str, int, float, bool, None; convert numpy arrays with torch.as_tensor, paths with str)"
    )


def _unwrap(net: torch.nn.Module) -> torch.nn.Module:
    """The plain module inside DDP / DataParallel / torch.compile wrappers (their state-dict keys
    carry 'module.' / '_orig_mod.' prefixes that a plain network would not load)."""
    while True:
        if isinstance(net, (torch.nn.parallel.DistributedDataParallel, torch.nn.DataParallel)):
            net = net.module
        elif hasattr(net, "_orig_mod") and isinstance(net._orig_mod, torch.nn.Module):
            net = net._orig_mod
        else:
            return net



def _checked(depth_net, pose_net, model_config, training_config, metadata):
    """What every checkpoint writer checks and records: the two (unwrapped) networks built from one
    ModelConfig, the training config as a dict, and the metadata with creation time and torch version."""
    depth_net, pose_net = _unwrap(depth_net), _unwrap(pose_net)
    if not isinstance(depth_net, DepthNet) or not isinstance(pose_net, PoseNet):
        raise TypeError(f"expected a DepthNet and a PoseNet, got {type(depth_net).__name__} and {type(pose_net).__name__}")
    model_config = depth_net.cfg if model_config is None else model_config
    if config_to_dict(pose_net.cfg) != config_to_dict(model_config):
        raise ValueError("pose_net.cfg differs from model_config; build both networks from one ModelConfig")
    if training_config is not None and not isinstance(training_config, dict):
        training_config = config_to_dict(training_config)
    meta = {"created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), "torch_version": str(torch.__version__)}
    meta.update(metadata or {})
    return depth_net, pose_net, model_config, training_config, meta


def _header(model_config, training_config: dict | None, meta: dict) -> dict:
    """The entries every checkpoint file starts with (format, versions, configs, metadata)."""
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "scvo_version": _scvo_version(),
        "model_config": config_to_dict(model_config),
        "training_config": training_config,
        "metadata": meta,
    }

def save_checkpoint(
    path: str | os.PathLike,
    depth_net: DepthNet,
    pose_net: PoseNet,
    *,
    model_config: ModelConfig | None = None,
    training_config: dict | None = None,
    metadata: dict | None = None,
    extra: dict | None = None,
) -> Path:
    """Write both networks and their configs to ``path`` atomically; returns the path.

    ``model_config`` defaults to ``depth_net.cfg`` (the two nets must agree on it). ``training_config``
    may be a dataclass (converted with ``config_to_dict``) or a dict. Raises TypeError naming the
    offending entry if anything is not a tensor or plain Python value.
    """
    path = Path(path)
    depth_net, pose_net, model_config, training_config, meta = _checked(
        depth_net, pose_net, model_config, training_config, metadata)
    payload = {
        **_header(model_config, training_config, meta),
        "depth_net": {k: v.detach().cpu() for k, v in depth_net.state_dict().items()},
        "pose_net": {k: v.detach().cpu() for k, v in pose_net.state_dict().items()},
        "extra": extra,
    }
    for key in ("model_config", "training_config", "metadata", "extra"):
        _check_plain(payload[key], key)

    return _write_atomically(payload, path)


class CheckpointWriteError(OSError):
    """Writing a checkpoint failed (disk full, permissions); the file under the final name, if any,
    is the previous one, untouched. One line, for ``scvo: error: ...``."""

    def __init__(self, path: Path, exc: BaseException):
        import shutil

        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else type(exc).__name__
        try:
            free = shutil.disk_usage(path.parent).free
            where = f"; {free / 1e6:.1f} MB free there" + (" (disk full?)" if free < 64e6 else "")
        except OSError:
            where = ""
        kept = f"the previous {path.name} is unchanged" if path.exists() else f"no {path.name} was written"
        super().__init__(getattr(exc, "errno", None) or 0, f"{path}: could not write the checkpoint ({reason}{where}); {kept}")
        self.path = path

    def __str__(self) -> str:
        return self.strerror


@dataclass
class Checkpoint:
    """A loaded checkpoint. Networks are in eval mode (``build=False``: None, state dicts kept)."""

    path: Path
    model_config: ModelConfig
    depth_net: DepthNet | None
    pose_net: PoseNet | None
    training_config: dict | None = None
    metadata: dict = field(default_factory=dict)
    extra: dict | None = None
    format_version: int = FORMAT_VERSION
    scvo_version: str = ""
    depth_state_dict: dict | None = None  # only with build=False
    pose_state_dict: dict | None = None  # only with build=False


def _key_report(name: str, own: dict, loaded: dict) -> list[str]:
    missing = sorted(set(own) - set(loaded))
    unexpected = sorted(set(loaded) - set(own))
    mismatched = [
        f"{k} (file {tuple(loaded[k].shape)}, model {tuple(own[k].shape)})"
        for k in sorted(set(own) & set(loaded))
        if isinstance(loaded[k], torch.Tensor) and loaded[k].shape != own[k].shape
    ]
    out = []
    if missing:
        out.append(f"{name} missing keys: {', '.join(missing)}")
    if unexpected:
        out.append(f"{name} unexpected keys: {', '.join(unexpected)}")
    if mismatched:
        out.append(f"{name} shape mismatch: {', '.join(mismatched)}")
    return out


def _read(path: Path, map_location) -> dict:
    if not path.exists():
        raise CheckpointError(f"{path}: checkpoint file not found")
    if path.is_dir():
        raise CheckpointError(f"{path}: is a folder, expected a checkpoint file")
    try:
        data = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        if "weights_only" in str(exc) or "Weights only" in str(exc):
            raise CheckpointError(
                f"{path}: holds objects other than tensors and plain values; refusing to unpickle it "
                "(not a scvo checkpoint, or written by something else)"
            ) from None
        raise CheckpointError(f"{path}: truncated or not a scvo checkpoint ({exc})") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, ValueError, OSError) as exc:
        raise CheckpointError(f"{path}: truncated or not a scvo checkpoint ({type(exc).__name__}: {exc})") from None
    except (KeyError, IndexError, TypeError, AttributeError, ImportError, MemoryError, OverflowError) as exc:
        # a file that is not a zip falls back to torch's legacy pickle reader, which fails on text
        # or random bytes with whatever the first opcode trips (``echo hello > x.ckpt``: KeyError 101)
        raise CheckpointError(
            f"{path}: not a scvo checkpoint (not a torch.save file; {type(exc).__name__} while unpickling)"
        ) from None
    if not isinstance(data, dict) or data.get("format") != FORMAT_NAME:
        raise CheckpointError(f"{path}: not a scvo checkpoint (no '{FORMAT_NAME}' header)")
    return data


def load_checkpoint(path: str | os.PathLike, map_location="cpu", *, build: bool = True) -> Checkpoint:
    """Read a checkpoint written by ``save_checkpoint`` (weights_only: no pickled code runs).

    ``build=True`` rebuilds DepthNet and PoseNet from the stored ModelConfig, loads the weights
    strictly and puts both in eval mode. Every failure is a ``CheckpointError`` (a ValueError) naming
    the file: missing, truncated/corrupt, newer format, config it cannot parse, keys or shapes that
    do not fit (listed).
    """
    path = Path(path)
    if isinstance(map_location, (str, torch.device)) and torch.device(map_location).type == "cuda":
        if not torch.cuda.is_available():
            raise CheckpointError(f"{path}: map_location={str(map_location)!r} but CUDA is not available")
    data = _decode_compact(_read(path, map_location), path)  # compact inference files: float32 weights
    version = data.get("format_version")
    if not isinstance(version, int) or version < 1:
        raise CheckpointError(f"{path}: bad format_version {version!r}")
    if version > FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint format version {version} (written by scvo {data.get('scvo_version', '?')}) "
            f"is newer than this scvo {_scvo_version()} can read (up to {FORMAT_VERSION}); upgrade scvo"
        )
    missing = [k for k in ("model_config", "depth_net", "pose_net") if k not in data]
    if missing:
        raise CheckpointError(f"{path}: incomplete checkpoint, missing entries: {', '.join(missing)}")
    try:
        model_config = config_from_dict(ModelConfig, data["model_config"], where=f"{path}: model_config")
    except ValueError as exc:
        raise CheckpointError(str(exc)) from None

    ckpt = Checkpoint(
        path=path,
        model_config=model_config,
        depth_net=None,
        pose_net=None,
        training_config=data.get("training_config"),
        metadata=data.get("metadata") or {},
        extra=data.get("extra"),
        format_version=version,
        scvo_version=str(data.get("scvo_version", "")),
    )
    if not build:
        ckpt.depth_state_dict, ckpt.pose_state_dict = data["depth_net"], data["pose_net"]
        return ckpt

    depth_net, pose_net = DepthNet(model_config), PoseNet(model_config)
    problems = _key_report("depth_net", depth_net.state_dict(), data["depth_net"])
    problems += _key_report("pose_net", pose_net.state_dict(), data["pose_net"])
    if problems:
        raise CheckpointError(f"{path}: weights do not fit the networks of its model_config; " + "; ".join(problems))
    depth_net.load_state_dict(data["depth_net"], strict=True)
    pose_net.load_state_dict(data["pose_net"], strict=True)
    ckpt.depth_net, ckpt.pose_net = depth_net.eval(), pose_net.eval()
    if isinstance(map_location, (str, torch.device)):
        ckpt.depth_net.to(map_location)
        ckpt.pose_net.to(map_location)
    return ckpt


# --- compact inference checkpoints (weights only, for running and shipping) ---------------------
#
# An inference checkpoint is a normal scvo checkpoint file (same header, config and metadata; no
# optimiser or RNG state) whose weights are stored compactly under ``compact``:
#
#     compact: {"encoding": "float16" | "int8",
#               "depth_net": {key: tensor | {"q": int8 tensor, "scale": float32 (out_channels,)}},
#               "pose_net":  {...}}
#     depth_net: {}, pose_net: {}        (filled from ``compact`` when the file is read)
#
# "float16": every weight with 2+ dimensions (convolutions, linear layers) in float16. "int8": those
# weights as symmetric per-output-channel int8 with a float32 scale per channel (w ~ q * scale,
# |q| <= 127). 1-D tensors (biases, BatchNorm) stay float32 and integer buffers as they are in both.
# ``load_checkpoint`` decodes them into float32 state dicts, so every reader of checkpoints accepts
# them (an older reader without the decoder refuses the file: its depth_net is empty).

COMPACT_ENCODINGS = ("float16", "int8")
INFERENCE_NAME = "model.ckpt"  # the inference file written beside a run's last.ckpt


def _encode_tensor(t: torch.Tensor, encoding: str):
    t = t.detach().cpu()
    if not t.is_floating_point() or t.dim() < 2:
        return t.float() if t.is_floating_point() else t
    if encoding == "float16":
        return t.to(torch.float16)
    w = t.float()
    scale = w.abs().amax(dim=tuple(range(1, w.dim()))) / 127.0
    scale = torch.where(scale > 0, scale, torch.ones_like(scale))
    q = torch.round(w / scale.view(-1, *([1] * (w.dim() - 1)))).clamp_(-127, 127).to(torch.int8)
    return {"q": q, "scale": scale}


def _decode_tensor(v, where: str) -> torch.Tensor:
    if isinstance(v, torch.Tensor):
        return v.float() if v.is_floating_point() else v
    if isinstance(v, dict) and set(v) == {"q", "scale"}:
        q, scale = v["q"], v["scale"]
        if q.dtype != torch.int8 or scale.dim() != 1 or scale.shape[0] != q.shape[0]:
            raise CheckpointError(f"{where}: bad int8 weight (q {q.dtype} {tuple(q.shape)}, scale {tuple(scale.shape)})")
        return q.float() * scale.float().view(-1, *([1] * (q.dim() - 1)))
    raise CheckpointError(f"{where}: not an encoded weight ({type(v).__name__})")


def _decode_compact(data: dict, path: Path) -> dict:
    """``data`` with ``compact`` weights decoded into float32 ``depth_net`` / ``pose_net`` (a file
    without ``compact`` comes back unchanged)."""
    compact = data.get("compact")
    if compact is None:
        return data
    if not isinstance(compact, dict) or compact.get("encoding") not in COMPACT_ENCODINGS:
        enc = compact.get("encoding") if isinstance(compact, dict) else compact
        raise CheckpointError(f"{path}: unknown compact weight encoding {enc!r} (known: {', '.join(COMPACT_ENCODINGS)})")
    out = dict(data)
    for net in ("depth_net", "pose_net"):
        weights = compact.get(net)
        if not isinstance(weights, dict):
            raise CheckpointError(f"{path}: compact checkpoint without {net} weights")
        out[net] = {k: _decode_tensor(v, f"{path}: {net}.{k}") for k, v in weights.items()}
    out.pop("compact")
    return out


def _write_atomically(payload: dict, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except (OSError, RuntimeError) as exc:
        # a full disk shows as OSError(ENOSPC) or as torch's zip writer failing (RuntimeError)
        raise CheckpointWriteError(path, exc) from None
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def save_inference_checkpoint(
    path: str | os.PathLike,
    depth_net: DepthNet,
    pose_net: PoseNet,
    *,
    encoding: str = "float16",
    model_config: ModelConfig | None = None,
    training_config: dict | None = None,
    metadata: dict | None = None,
) -> Path:
    """Write the two networks' weights only (no optimiser, no resume state), ``encoding`` float16
    (half the size of float32) or int8 (a quarter; per-channel scales), atomically. The file loads
    with ``load_checkpoint`` like any checkpoint; ``scvo run`` / ``DepthPredictor`` accept it."""
    if encoding not in COMPACT_ENCODINGS:
        raise ValueError(f"encoding must be one of {', '.join(COMPACT_ENCODINGS)}, got {encoding!r}")
    path = Path(path)
    depth_net, pose_net, model_config, training_config, meta = _checked(
        depth_net, pose_net, model_config, training_config, metadata)
    meta["weights_encoding"] = encoding
    payload = {
        **_header(model_config, training_config, meta),
        "depth_net": {},
        "pose_net": {},
        "extra": None,
        "compact": {
            "encoding": encoding,
            "depth_net": {k: _encode_tensor(v, encoding) for k, v in depth_net.state_dict().items()},
            "pose_net": {k: _encode_tensor(v, encoding) for k, v in pose_net.state_dict().items()},
        },
    }
    for key in ("model_config", "training_config", "metadata"):
        _check_plain(payload[key], key)
    return _write_atomically(payload, path)


def export_inference_checkpoint(src: str | os.PathLike, dst: str | os.PathLike, *, encoding: str = "float16",
                                metadata: dict | None = None) -> Path:
    """The inference file of checkpoint ``src`` (e.g. a training ``last.ckpt``) written to ``dst``:
    same weights and configs, no resume state. Returns ``dst``."""
    ckpt = load_checkpoint(src, map_location="cpu")
    meta = dict(ckpt.metadata)
    meta.pop("weights_encoding", None)
    meta.update({"source": str(src)}, **(metadata or {}))
    return save_inference_checkpoint(dst, ckpt.depth_net, ckpt.pose_net, encoding=encoding,
                                     model_config=ckpt.model_config, training_config=ckpt.training_config,
                                     metadata=meta)


DEFAULT_MODEL_NAME = "scvo_default.ckpt"


def default_model_path() -> Path:
    """The compact model that ships inside the package (``depth/weights/scvo_default.ckpt``): the
    default network of monocular ``scvo run`` and the warm start of adaptation. A CheckpointError
    saying how to get a model when the file is missing (a source tree without the weights)."""
    path = Path(__file__).resolve().parent / "weights" / DEFAULT_MODEL_NAME
    if not path.is_file():
        raise CheckpointError(
            f"{path}: the shipped default model is missing from this installation; pass --checkpoint CKPT, "
            "train one (scvo train --mode v1 --data SEQ --out DIR) or remake it (python benches/train_default_model.py)"
        )
    return path
