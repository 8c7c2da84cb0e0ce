"""SC-Depth V1 / SC-DepthV3 loss terms, one small module each; ``training.objective`` combines them."""

from training.losses.automask import auto_mask
from training.losses.geometry_consistency import depth_inconsistency, geometry_consistency_loss, self_discovered_mask
from training.losses.min_reprojection import Selection, min_reprojection
from training.losses.normals import normal_matching_loss, normal_validity, pseudo_depth_valid
from training.losses.photo_geometry import ImageStack, PhotoGeometry, photo_geometry_losses, prepare_images
from training.losses.photometric import photometric_error
from training.losses.ranking import confident_ranking_loss, old_ranking_loss, ranking_labels
from training.losses.relative_normal import relative_normal_loss
from training.losses.sampling import (
    PointPairs,
    dynamic_focused_pairs,
    edge_guided_pairs,
    gather_pixels,
    image_edges,
    random_pairs,
)
from training.losses.smoothness import edge_aware_smoothness, image_gradients
from training.losses.ssim import Moments, local_moments, ssim_map

__all__ = [
    "auto_mask", "depth_inconsistency", "geometry_consistency_loss", "self_discovered_mask", "Selection",
    "min_reprojection", "normal_matching_loss", "normal_validity", "pseudo_depth_valid", "ImageStack",
    "PhotoGeometry", "photo_geometry_losses", "prepare_images", "photometric_error", "confident_ranking_loss",
    "old_ranking_loss", "ranking_labels", "relative_normal_loss", "PointPairs", "dynamic_focused_pairs",
    "edge_guided_pairs", "gather_pixels", "image_edges", "random_pairs", "edge_aware_smoothness",
    "image_gradients", "Moments", "local_moments", "ssim_map",
]
