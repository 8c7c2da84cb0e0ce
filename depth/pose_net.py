"""PoseNet: relative 6-DoF pose of two stacked frames (ResNet encoder with a 6-channel first layer
and a four-convolution decoder, as in SC-Depth / Monodepth2)."""

from __future__ import annotations

import os

import torch
from torch import nn

from depth.config import ModelConfig
from depth.geometry import pose_vec_to_mat
from depth.image_input import ImageNormalizer, _graph_capture, check_image
from depth.resnet import ResNetEncoder, load_imagenet_weights


class PoseDecoder(nn.Module):
    """squeeze 1x1 -> 3x3 -> 3x3 -> 1x1 to 6 channels, averaged over the image."""

    def __init__(self, in_ch: int = 512, width: int = 256):
        super().__init__()
        self.squeeze = nn.Conv2d(in_ch, width, 1)
        self.conv1 = nn.Conv2d(width, width, 3, padding=1)
        self.conv2 = nn.Conv2d(width, width, 3, padding=1)
        self.out = nn.Conv2d(width, 6, 1)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.relu(self.squeeze(x))
        x = self.relu(self.conv1(x))
        x = self.relu(self.conv2(x))
        return self.out(x).mean(dim=(2, 3))


class PoseNet(nn.Module):
    """Relative camera pose between a target and a reference frame.

    ``PoseNet(cfg)(img_tgt, img_ref)`` -> (B, 6) pose vector ``(tx, ty, tz, rx, ry, rz)``:
    translation then axis-angle (rotation vector, radians), scaled by ``cfg.pose_scale`` (0.01) so
    an untrained net starts near identity. It stands for **T_ref_tgt**, the transform mapping points
    of the target camera frame into the reference camera frame (p_ref = T_ref_tgt @ p_tgt), i.e. the
    target camera's pose expressed in the reference camera. Convert with
    ``depth.pose_vec_to_mat(vec)`` -> (B, 4, 4), or call ``pose_matrix``.

    Training synthesises the target from the reference with it:
    ``depth.geometry.inverse_warp(img_ref, depth_tgt, pose_vec_to_mat(PoseNet(tgt, ref)), K)``.

    Chaining into a trajectory of camera-to-world poses (frames ... prev, cur)::

        T_prev_cur = pose_vec_to_mat(pose_net(img_cur, img_prev))  # tgt = cur, ref = prev
        T_world_cur = T_world_prev @ T_prev_cur

    Inputs: two (B, 3, H, W) uint8 or [0, 1] float images of the same shape, H and W multiples of 32.
    """

    def __init__(self, cfg: ModelConfig | None = None):
        super().__init__()
        self.cfg = cfg = ModelConfig() if cfg is None else cfg
        self.pose_scale = float(cfg.pose_scale)
        self.normalize = ImageNormalizer(2)
        self.encoder = ResNetEncoder(cfg.num_layers, num_input_images=2)
        self.decoder = PoseDecoder(self.encoder.num_ch_enc[-1])

    def forward(self, img_tgt: torch.Tensor, img_ref: torch.Tensor) -> torch.Tensor:
        if not _graph_capture():
            check_image(img_tgt, "img_tgt")
            check_image(img_ref, "img_ref")
            if img_tgt.shape != img_ref.shape or img_tgt.dtype != img_ref.dtype:
                raise ValueError(
                    f"img_tgt and img_ref must have the same shape and dtype, got {tuple(img_tgt.shape)} "
                    f"{img_tgt.dtype} and {tuple(img_ref.shape)} {img_ref.dtype}"
                )
        x = self.normalize(torch.cat([img_tgt, img_ref], dim=1))
        return self.pose_scale * self.decoder(self.encoder(x)[-1])

    def pose_matrix(self, img_tgt: torch.Tensor, img_ref: torch.Tensor) -> torch.Tensor:
        """T_ref_tgt as (B, 4, 4) matrices."""
        return pose_vec_to_mat(self(img_tgt, img_ref))

    def load_imagenet_encoder(self, path: str | os.PathLike) -> None:
        """Initialise the encoder from a local torchvision-format ImageNet ResNet state dict (the RGB
        filters of the first layer are repeated for both frames and halved)."""
        load_imagenet_weights(self.encoder, path, num_input_images=2)
