"""A plain eager float32 reference implementation of SC-DepthV3's networks, objective and training
step, written the way sc_depth_pl writes them (which cannot be installed here), as the baseline of
the speed ratios in benches/bench_train.py and benches/bench_depth.py.

No fusion, no channels-last, no autocast, no shared work between directions or depth scales: one
``inverse_warp`` per (image pair, direction) with its own ``grid_sample`` calls, an SSIM that pools
all five moments per pair, ``nn.ReflectionPad2d`` modules before the convolutions, separate network
calls per frame, ``torch.optim.Adam`` with its defaults. The *semantics* are scvo's
(method.md as ``training.objective`` pins it: which pixels count, min reprojection over the target's
pixels, auto-masking, M_s weighting), so ``reference_objective`` equals ``compute_objective`` on the
same inputs (tests/training/test_reference_objective.py); the pair samplers are scvo's own functions,
so both draw the same pairs from one generator.
"""

from benches.reference.losses import reference_objective
from benches.reference.networks import RefDepthNet, RefPoseNet, load_scvo_weights
from benches.reference.train_step import ReferenceTrainer

__all__ = ["reference_objective", "RefDepthNet", "RefPoseNet", "load_scvo_weights", "ReferenceTrainer"]
