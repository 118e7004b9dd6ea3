"""The road depth-plane consistency E_r: the depth of road pixels against the depth the Ground-CNN's plane induces.

For a road pixel p the plane N^T P + h = 0 (METHOD.md) induces the depth G = -h / (N^T K^-1 p)
(geometry.plane_depth); the Depth-CNN says D. E_r is the mean of |log D - log G| over the road
mask: a relative, scale-free residual, so a road point 40 m ahead weighs as much as one 5 m ahead.

Why it is needed: photometric and homography terms are unchanged when depth, translation and the
camera height are scaled together (the homography sees only t / h), so nothing but where h starts
holds the metric scale, and a longer translation with the plane tilted forwards fits the road
almost as well as the truth. Tying the plane to the road pixels' own depth removes that freedom:
with s = h_c / h_t the residual is the same whether written with (D, h_t) or with the metric
(s D, h_c), and only the true scale satisfies photometric, homography and E_r together.
Peers tie depth and plane the same way (VADepth's height loss, GroCo's plane-induced depth, a plane
fit with detached targets in Wagstaff & Kelly).
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from ..geometry import plane_depth

ROUTINGS = ("both", "plane", "depth")


class RoadDepthLossOutput(NamedTuple):
    """loss (scalar), residual (B, 1, H, W) log D - log G (0 outside the weight), weight (B, 1, H, W) pixels used."""

    loss: torch.Tensor
    residual: torch.Tensor
    weight: torch.Tensor

    @property
    def num_pixels(self) -> torch.Tensor:
        return self.weight.sum()


def check_plane_term_inputs(depth: torch.Tensor, normal: torch.Tensor, height: torch.Tensor, inv_K: torch.Tensor,
                            mask: torch.Tensor, mask_name: str, sample_valid: torch.Tensor | None = None) -> None:
    """ValueError naming the argument unless depth is (B, 1, H, W), normal (B, 3), height (B,), inv_K (B, 3, 3),
    the mask (B, 1, H, W) and sample_valid None or (B,): the inputs of a term that compares depth with a plane
    (E_r here, E_c in losses.vehicle_contact)."""
    if depth.dim() != 4 or depth.shape[1] != 1:
        raise ValueError(f"depth must have shape (B, 1, H, W), got {tuple(depth.shape)}")
    b, _, h, w = depth.shape
    if normal.shape != (b, 3):
        raise ValueError(f"normal must have shape ({b}, 3), got {tuple(normal.shape)}")
    if height.shape != (b,):
        raise ValueError(f"height must have shape ({b},), got {tuple(height.shape)}")
    if inv_K.shape != (b, 3, 3):
        raise ValueError(f"inv_K must have shape ({b}, 3, 3), got {tuple(inv_K.shape)}")
    if mask.shape != (b, 1, h, w):
        raise ValueError(f"{mask_name} must have shape ({b}, 1, {h}, {w}), got {tuple(mask.shape)}")
    if sample_valid is not None and sample_valid.shape != (b,):
        raise ValueError(f"sample_valid must have shape ({b},), got {tuple(sample_valid.shape)}")


def road_depth_loss(
    depth: torch.Tensor,
    normal: torch.Tensor,
    height: torch.Tensor,
    inv_K: torch.Tensor,
    road_mask: torch.Tensor,
    sample_valid: torch.Tensor | None = None,
    routing: str = "both",
    max_plane_depth: float = 40.0,
) -> RoadDepthLossOutput:
    """Mean |log D - log G| over road pixels whose ray meets the plane within max_plane_depth metres.

    Args:
        depth: (B, 1, H, W) the Depth-CNN's depth D in the units of `height` (the network's own units
            with the Ground-CNN's h_t; equivalently s D with the calibrated h_c).
        normal: (B, 3) unit plane normal N_t (pointing up, METHOD.md); height: (B,) h_t > 0.
        inv_K: (B, 3, 3) inverse intrinsics at the resolution of `depth`.
        road_mask: (B, 1, H, W) road mask of the target frame, {0, 1}.
        sample_valid: optional (B,) bool; False drops the sample (no road mask for it).
        routing: which networks the term trains: `both`, `plane` (the depth is a detached target: the
            Ground-CNN follows the road's depth) or `depth` (the plane is a detached target).
        max_plane_depth: pixels whose plane-induced depth exceeds this (near the horizon, where a
            0.1 deg tilt moves G by metres) or whose ray misses the plane are left out.

    Returns:
        RoadDepthLossOutput(loss, residual, weight); with no pixel left the loss is an exact 0 tied to
        the graph and num_pixels is 0.
    """
    check_plane_term_inputs(depth, normal, height, inv_K, road_mask, "road_mask", sample_valid)
    b, _, h, w = depth.shape
    if routing not in ROUTINGS:
        raise ValueError(f"routing must be one of {ROUTINGS}, got {routing!r}")
    if not max_plane_depth > 0:
        raise ValueError(f"max_plane_depth must be > 0 metres, got {max_plane_depth!r}")
    # float32: log-depth residuals of a few per cent are below bf16's resolution (METHOD.md).
    with torch.autocast(device_type=depth.device.type, enabled=False):
        depth, normal, height = depth.float(), normal.float(), height.float()
        if routing == "plane":
            depth = depth.detach()
        elif routing == "depth":
            normal, height = normal.detach(), height.detach()
        induced = plane_depth(inv_K.float(), normal, height, (h, w))
        hits = torch.isfinite(induced) & (induced <= max_plane_depth)
        weight = road_mask.float() * hits.float()
        if sample_valid is not None:
            weight = weight * sample_valid.float().view(b, 1, 1, 1)
        # where the ray misses, G is inf: a finite stand-in keeps the graph free of inf * 0
        residual = torch.log(depth.clamp(min=1e-6)) - torch.log(torch.where(hits, induced, torch.ones_like(induced)))
        residual = residual * weight
        loss = residual.abs().sum() / weight.sum().clamp(min=1.0)
    return RoadDepthLossOutput(loss, residual, weight)
