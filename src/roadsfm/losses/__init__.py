"""The training losses as pure functions: photometric, smoothness, road homography, scale step (METHOD.md)."""

from .homography import HomographyLossOutput, homography_loss
from .photometric import (
    IDENTITY_TIE_BREAK,
    SSIM_WEIGHT,
    identity_error,
    min_reprojection_losses,
    photometric_error,
    photometric_errors,
    reprojection_loss,
    ssim_map,
)
from .scale import SCALE_MODES, apply_scale, depth_scale
from .smoothness import smoothness_loss

__all__ = [
    "IDENTITY_TIE_BREAK",
    "SCALE_MODES",
    "SSIM_WEIGHT",
    "HomographyLossOutput",
    "apply_scale",
    "depth_scale",
    "homography_loss",
    "identity_error",
    "min_reprojection_losses",
    "photometric_error",
    "photometric_errors",
    "reprojection_loss",
    "smoothness_loss",
    "ssim_map",
]
