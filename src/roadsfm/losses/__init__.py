"""The training losses as pure functions: photometric, smoothness, road homography, road depth-plane
consistency, scale step (METHOD.md)."""

from .homography import HomographyLossOutput, homography_loss
from .photometric import IDENTITY_TIE_BREAK, SSIM_WEIGHT, identity_error, photometric_error, reprojection_loss, ssim_map
from .road_depth import ROUTINGS, RoadDepthLossOutput, road_depth_loss
from .scale import SCALE_MODES, apply_scale, depth_scale
from .smoothness import smoothness_loss

__all__ = [
    "IDENTITY_TIE_BREAK",
    "ROUTINGS",
    "SCALE_MODES",
    "SSIM_WEIGHT",
    "HomographyLossOutput",
    "RoadDepthLossOutput",
    "apply_scale",
    "depth_scale",
    "homography_loss",
    "identity_error",
    "photometric_error",
    "reprojection_loss",
    "road_depth_loss",
    "smoothness_loss",
    "ssim_map",
]
