"""`depth`: the SC-DepthV3 networks and everything around them.

- ``DepthNet``, ``PoseNet``: the networks (``PoseNet(tgt, ref)`` -> (B, 6) (t, axis-angle) of
  T_ref_tgt; ``pose_vec_to_mat`` turns it into 4x4).
- ``save_checkpoint`` / ``load_checkpoint`` -> ``Checkpoint``: one weights_only-safe file for both.
- ``DepthPredictor``: inference at any resolution (depth with matching K, poses, descriptors).
- ``depth.geometry``: camera conventions; ``depth.config``: typed configs; ``depth.export``: ONNX.

Heavy submodules are imported lazily so ``import depth.geometry`` stays light.
"""

from depth.config import ModelConfig
from depth.errors import CheckpointError, WeightsError
from depth.geometry import mat_to_pose_vec, pose_vec_to_mat

_LAZY = {
    "DepthNet": "depth.depth_net",
    "PoseNet": "depth.pose_net",
    "save_checkpoint": "depth.checkpoint",
    "load_checkpoint": "depth.checkpoint",
    "Checkpoint": "depth.checkpoint",
    "DepthPredictor": "depth.predictor",
    "DepthPrediction": "depth.predictor",
    "load_imagenet_weights": "depth.resnet",
    "ResNetEncoder": "depth.resnet",
}

__all__ = [
    "ModelConfig",
    "CheckpointError",
    "WeightsError",
    "pose_vec_to_mat",
    "mat_to_pose_vec",
    *_LAZY,
]


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'depth' has no attribute {name!r}")
