"""Typed configuration of the training data (the one source of its defaults), and size presets."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

from training.pseudo_depth.config import PseudoDepthConfig

SIZE_MULTIPLE = 32  # the DepthNet's encoder downsamples 5 times: H and W must be multiples of 32

# (W, H). The authors' training sizes, then small sizes for CPU runs.
PRESETS: dict[str, tuple[int, int]] = {
    "kitti": (832, 256),
    "ddad": (640, 384),
    "nyu": (320, 256),
    "tum": (320, 256),
    "bonn": (320, 256),
    "cpu-small": (160, 128),
    "cpu-tiny": (96, 64),
}


def check_size(width: int, height: int, where: str = "data size") -> tuple[int, int]:
    """Validate a network input size: positive multiples of 32, else a clear error."""
    bad = [f"{name} {v}" for name, v in (("width", width), ("height", height)) if v <= 0 or v % SIZE_MULTIPLE]
    if bad:
        def near(v):
            return max(SIZE_MULTIPLE, int(round(v / SIZE_MULTIPLE)) * SIZE_MULTIPLE)

        raise ValueError(
            f"{where} {width}x{height}: {' and '.join(bad)} not a positive multiple of {SIZE_MULTIPLE} "
            f"(the depth network needs it; nearest valid size {near(width)}x{near(height)})"
        )
    return int(width), int(height)


def preset_size(name: str) -> tuple[int, int]:
    try:
        return PRESETS[name.lower()]
    except KeyError:
        raise ValueError(f"unknown size preset {name!r} (known: {', '.join(PRESETS)})") from None


@dataclass
class SequenceSpec:
    """One training sequence: its path and the options for ``sequences.open_sequence``."""

    path: str = ""
    options: dict[str, Any] = field(default_factory=dict)  # e.g. {"depth_scale": 1000, "K": [fx, fy, cx, cy]}


@dataclass
class ColorJitterConfig:
    """Photometric jitter, identical for the three frames of a snippet; never touches pseudo-depth."""

    enabled: bool = False
    brightness: float = 0.2  # factor drawn from [1 - b, 1 + b]
    contrast: float = 0.2  # factor drawn from [1 - c, 1 + c], blended with the mean grey
    saturation: float = 0.2  # factor drawn from [1 - s, 1 + s], blended with the greyscale image
    hue: float = 0.02  # shift drawn from [-h, h], in turns of the hue circle (0.5 = opposite colour)


@dataclass
class AugmentConfig:
    """Geometric augmentation (scale up, crop back, flip) applied to the training split only."""

    enabled: bool = True
    scale_min: float = 1.0
    scale_max: float = 1.15  # the authors' RandomScaleCrop range
    hflip_prob: float = 0.5
    color_jitter: ColorJitterConfig = field(default_factory=ColorJitterConfig)


@dataclass
class StaticFilterConfig:
    """Drop snippets where the camera barely moved (computed once per sequence, cached).

    ``flow``: median dense optical-flow magnitude (OpenCV Farneback at ``analysis_width``), in pixels
    at the *training* resolution — the unit the photometric loss sees. ``intensity``: mean absolute
    grey-level difference (0-255), computed in float (a uint8 difference wraps around). A snippet is
    kept when both its pairs (t-k, t) and (t, t+k) move at least ``min_motion``.
    """

    measure: Literal["flow", "intensity", "none"] = "flow"
    min_motion: float = 0.25
    analysis_width: int = 160


@dataclass
class DataConfig:
    sequences: list[SequenceSpec | str] = field(default_factory=list)
    width: int = 320
    height: int = 256
    frame_skip: int = 1  # references of target t are t - k and t + k
    resize: Literal["stretch", "crop"] = "stretch"  # to the training aspect: stretch (authors) or centre crop
    static_filter: StaticFilterConfig = field(default_factory=StaticFilterConfig)
    val_split: Literal["none", "sequence", "range"] = "none"
    val_fraction: float = 0.1  # "range": last fraction of each sequence; "sequence": of the sequences
    val_sequences: list[str] = field(default_factory=list)  # "sequence": paths or names held out
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    pseudo_depth: PseudoDepthConfig = field(default_factory=PseudoDepthConfig)
    load_depth_gt: bool = True  # ground-truth depth / masks in validation samples (never in training samples)
    load_masks: bool = True
    cache_dir: str = ""  # decoded-frame cache; "" = $SCVO_CACHE_DIR or ~/.cache/scvo/frames
    cache_scale: float = 0.0  # cache at training size x this; 0 = augment.scale_max (crops keep detail)
    num_workers: int = 2
    seed: int = 0
    # A sequence that states no intrinsics (K guessed from a field of view) is refused, as by
    # ``scvo run`` (``sequences.intrinsics.require_stated_intrinsics``): a guessed K bends every warp
    # the losses make. True (``scvo train/adapt --guess-intrinsics``) accepts the guess.
    accept_guessed_intrinsics: bool = False

    def __post_init__(self):
        self.sequences = [s if isinstance(s, SequenceSpec) else SequenceSpec(path=str(s)) for s in self.sequences]
        check_size(self.width, self.height)
        if self.frame_skip < 1:
            raise ValueError(f"data.frame_skip must be >= 1, got {self.frame_skip}")
        a = self.augment
        if not 1.0 <= a.scale_min <= a.scale_max:
            raise ValueError(f"augment scale range must satisfy 1 <= scale_min <= scale_max, got {a.scale_min}..{a.scale_max}")
        if not 0.0 <= a.hflip_prob <= 1.0:
            raise ValueError(f"augment.hflip_prob must be in [0, 1], got {a.hflip_prob}")
        if not 0.0 < self.val_fraction < 1.0:
            raise ValueError(f"data.val_fraction must be in (0, 1), got {self.val_fraction}")
        if self.cache_scale and self.cache_scale < 1.0:
            raise ValueError(f"data.cache_scale must be >= 1 (or 0 for scale_max), got {self.cache_scale}")
        if self.static_filter.analysis_width < 16:
            raise ValueError(f"static_filter.analysis_width must be >= 16, got {self.static_filter.analysis_width}")

    @property
    def size(self) -> tuple[int, int]:
        return self.width, self.height

    def cache_size(self) -> tuple[int, int]:
        """(W, H) at which decoded frames are cached: the training size x the largest scale."""
        s = self.cache_scale or self.augment.scale_max
        return math.ceil(round(self.width * s, 6)), math.ceil(round(self.height * s, 6))

    @classmethod
    def from_preset(cls, preset: str, **kwargs) -> "DataConfig":
        """A config at a preset's size (``DataConfig.from_preset("tum", sequences=[...])``)."""
        width, height = preset_size(preset)
        return cls(width=width, height=height, **kwargs)
