"""The training losses as pure functions: photometric, smoothness, road homography, road depth-plane
consistency, the lateral motion prior, the vertical-structure term, the road step sweep, the vehicle contact ceiling,
the height prior, scale step (METHOD.md)."""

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
from .motion import lateral_motion_loss, lateral_residual
from .road_depth import ROUTINGS, RoadDepthLossOutput, road_depth_loss
from .scale import SCALE_MODES, apply_scale, depth_scale, height_prior_loss, scaled_height
from .smoothness import smoothness_loss
from .step_sweep import StepSweep, road_forward, step_sweep_loss, sweep_grids, sweep_step_length
from .vehicle_contact import VehicleContactOutput, contact_ceiling, vehicle_contact_loss
from .vertical import vertical_loss

__all__ = [
    "IDENTITY_TIE_BREAK",
    "ROUTINGS",
    "SCALE_MODES",
    "SSIM_WEIGHT",
    "HomographyLossOutput",
    "RoadDepthLossOutput",
    "StepSweep",
    "VehicleContactOutput",
    "apply_scale",
    "contact_ceiling",
    "depth_scale",
    "height_prior_loss",
    "homography_loss",
    "identity_error",
    "lateral_motion_loss",
    "lateral_residual",
    "min_reprojection_losses",
    "photometric_error",
    "photometric_errors",
    "reprojection_loss",
    "road_depth_loss",
    "road_forward",
    "scaled_height",
    "smoothness_loss",
    "step_sweep_loss",
    "sweep_grids",
    "sweep_step_length",
    "ssim_map",
    "vehicle_contact_loss",
    "vertical_loss",
]
