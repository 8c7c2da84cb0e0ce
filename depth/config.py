"""The networks' typed config, ``ModelConfig`` (saved in every checkpoint).

The dataclass <-> YAML helpers (load/save/overrides) live in ``scvo_base.config``.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass
class ModelConfig:
    """What is needed to rebuild the two networks; saved in every checkpoint."""

    width: int = 320  # network input width (W)
    height: int = 256  # network input height (H)
    min_depth: float = 0.1  # depth = 1 / (a * sigmoid + b) bounded to [min_depth, max_depth]
    max_depth: float = 100.0
    num_layers: int = 18  # ResNet depth of both encoders
    num_scales: int = 4  # DepthNet outputs in training (full, 1/2, 1/4, 1/8)
    pose_scale: float = 0.01  # PoseNet output scaling, keeps initial poses near identity
