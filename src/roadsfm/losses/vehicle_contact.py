"""E_c, the vehicle contact ceiling: a vehicle is no farther than the road it stands on (this project's
addition, not in the paper).

A car that drives with the camera barely moves in the image, and the photometric loss explains it best as
far away: after 2,350 steps the Depth-CNN put 91-97 % of the moving cars' pixels too far on new drives, at an
Abs Rel of 0.39-0.86 against 0.10-0.13 on the static pixels (BENCHMARKS.md, issue 9 D). Monodepth2's
auto-mask catches only cars at exactly the camera's speed.

The road plane bounds such a car from above without knowing whether it moves. Take a column of the image
and the lowest pixel of the vehicle mask in it (a segmenter's vehicle classes: every car, parked or not).
Its ray meets the car first and the ground behind it, so the car is no farther than G_b, the depth at which
that ray meets the Ground-CNN's plane (geometry.plane_depth). The car's rear and sides are vertical, so
they keep about that depth up the column: E_c is the mean over the column's vehicle pixels of
max(0, log D - log G_b), a one-sided relative residual. It is zero for every car whose depth is right,
moving or parked. Only the pixels up to `max_height_m` above the ground at depth G_b count. Above that, a
column may show a farther car over the roof of a nearer one, for which the nearer car's contact is no
bound. With the camera at 1.65 m, a car's roof lies below that height, and so does anything seen over it.

The plane is a detached target: E_c trains the depth only, and the cars cannot tilt the road. D is in the
plane's units (the network's own depth with the Ground-CNN's h_t, as E_r).
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from ..geometry import plane_depth
from .road_depth import check_plane_term_inputs


class VehicleContactOutput(NamedTuple):
    """loss (scalar); ceiling (B, 1, H, W) G_b of each pixel's column (inf where none); weight (B, 1, H, W)
    the pixels bounded."""

    loss: torch.Tensor
    ceiling: torch.Tensor
    weight: torch.Tensor


def contact_ceiling(vehicle_mask: torch.Tensor, normal: torch.Tensor, height: torch.Tensor, inv_K: torch.Tensor,
                    max_height_m: float = 1.4, max_plane_depth: float = 40.0) -> tuple[torch.Tensor, torch.Tensor]:
    """(ceiling, bounded): the depth G_b (B, 1, H, W) at which the ray of each column's lowest vehicle pixel
    meets the plane N^T P + h = 0, and which vehicle pixels it bounds (B, 1, H, W) bool: those of the column
    no higher than max_height_m above the ground at depth G_b, in columns whose G_b is finite and at most
    max_plane_depth (a ray at the horizon meets the plane nowhere near the car).

    vehicle_mask: (B, 1, H, W) {0, 1}; normal (B, 3) unit, up (METHOD.md); height (B,) > 0; inv_K (B, 3, 3) at
    the mask's resolution."""
    b, _, h, w = vehicle_mask.shape
    inside = vehicle_mask > 0.5
    rows = torch.arange(h, device=vehicle_mask.device).view(1, 1, h, 1)
    lowest = torch.where(inside, rows, torch.full_like(rows, -1)).amax(dim=2, keepdim=True)  # (B, 1, 1, W)
    induced = plane_depth(inv_K, normal, height, (h, w))
    g = induced.gather(2, lowest.clamp(min=0))  # (B, 1, 1, W)
    column = (lowest >= 0) & torch.isfinite(g) & (g > 0) & (g <= max_plane_depth)
    # a pixel k rows above the lowest one lies about k G_b / f_y above the ground at depth G_b
    f_y = 1.0 / inv_K[:, 1, 1].view(b, 1, 1, 1)
    above = (lowest - rows).float() * torch.where(column, g, torch.zeros_like(g)) / f_y
    bounded = inside & column & (above <= max_height_m)
    ceiling = torch.where(column, g, torch.full_like(g, float("inf"))).expand(b, 1, h, w)
    return ceiling, bounded


def vehicle_contact_loss(depth: torch.Tensor, normal: torch.Tensor, height: torch.Tensor, inv_K: torch.Tensor,
                         vehicle_mask: torch.Tensor, sample_valid: torch.Tensor | None = None,
                         max_height_m: float = 1.4, max_plane_depth: float = 40.0) -> VehicleContactOutput:
    """E_c (module docstring): the mean over bounded vehicle pixels of max(0, log D - log G_b).

    depth: (B, 1, H, W) the Depth-CNN's depth in the units of `height`; normal (B, 3), height (B,): the
    Ground-CNN's plane (detached here); inv_K (B, 3, 3) at the depth's resolution; vehicle_mask (B, 1, H, W);
    sample_valid: optional (B,) bool, False drops a sample (no vehicle mask for it). With no pixel bounded the
    loss is an exact 0 tied to the graph.
    """
    check_plane_term_inputs(depth, normal, height, inv_K, vehicle_mask, "vehicle_mask", sample_valid)
    b = depth.shape[0]
    if not max_height_m > 0:
        raise ValueError(f"max_height_m must be > 0 metres, got {max_height_m!r}")
    if not max_plane_depth > 0:
        raise ValueError(f"max_plane_depth must be > 0 metres, got {max_plane_depth!r}")
    # float32: like E_r, residuals of a few per cent are below bf16's resolution (METHOD.md)
    with torch.autocast(device_type=depth.device.type, enabled=False):
        depth = depth.float()
        with torch.no_grad():
            ceiling, bounded = contact_ceiling(vehicle_mask.float(), normal.detach().float(), height.detach().float(),
                                               inv_K.float(), max_height_m, max_plane_depth)
            weight = bounded.float()
            if sample_valid is not None:
                weight = weight * sample_valid.float().view(b, 1, 1, 1)
            log_ceiling = torch.log(torch.where(bounded, ceiling, torch.ones_like(ceiling)))
        excess = torch.relu(torch.log(depth.clamp(min=1e-6)) - log_ceiling) * weight
        loss = excess.sum() / weight.sum().clamp(min=1.0)
    return VehicleContactOutput(loss, ceiling, weight)
