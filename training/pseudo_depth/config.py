"""Typed settings of a pseudo-depth teacher: shared by `scvo pseudo-depth` and the training data."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass
class PseudoDepthConfig:
    """Which teacher made (or makes) the pseudo-depth, and where its cached output lives.

    ``teacher`` is a spec: ``synthetic`` (the generator's ``pseudo_depth/`` folder),
    ``folder:PATH`` (precomputed maps; ``{seq}`` in PATH stands for the sequence folder),
    ``torchscript:FILE`` (a TorchScript ``.pt`` or torch.export ``.pt2`` file) or ``onnx:FILE``.
    An empty spec means no pseudo-depth.
    """

    teacher: str = ""
    kind: Literal["depth", "disparity"] = "depth"  # what the teacher outputs (disparity is inverted)
    name: str = ""  # cache folder name; "" = derived from the spec (e.g. "onnx-dpt_hybrid")
    cache_dir: str = ""  # "" = <sequence>/pseudo_depth_cache/<name>/; else <cache_dir>/<seq>-<hash>/<name>/
    input_size: tuple[int, int] | None = None  # model teachers: (W, H) fed to the model; None = image size
    mean: tuple[float, float, float] = IMAGENET_MEAN  # model teachers: input = (rgb/255 - mean) / std
    std: tuple[float, float, float] = IMAGENET_STD
    device: str = "cpu"  # torchscript teachers
    storage_size: tuple[int, int] | None = None  # (W, H) of the stored maps; None = the image size
    compute_missing: bool = False  # training data: run the teacher for frames that lack pseudo-depth
