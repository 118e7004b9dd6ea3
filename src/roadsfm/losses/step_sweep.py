"""The road step sweep E_t: the Pose-CNN's step along the road against the length that best fits the road.

The homography layer has no parameters, so for a target/source pair the road's L1 can be scored for any step
length L: H = K (R - L R d N^T / h) K^-1, with the plane (N, h) and rotation R the networks predict (detached)
and d the road's forward direction in frame t (`road_forward`). The Pose-CNN's yaw error moves the best
length, so the yaw is searched at the best length, and then the length again. Its pitch error moves it too,
but a joint search of pitch and length made the target worse on rendered roads: the two trade along a
shallow valley (BENCHMARKS.md, issue 9 C). The length L* whose warp fits the road mask best (the grid's
lowest cost, refined by a parabola through it and its neighbours) is a target for the Pose-CNN's step
along the road. E_t is the mean of | t . R d - L* | in metres over the samples whose sweep is trusted
(enough road pixels, a minimum inside the grid, a cost that varies along it).

Why: in a few hundred steps the Pose-CNN learnt a nearly constant step whatever the speed (BENCHMARKS.md,
issue 9 C). E_h's gradient on the step comes from bilinear sampling, a local signal, and the photometric loss
ties the step to the depth's scale, which is still moving early in training. The sweep is a global search
of the same road fit that E_h scores, and E_t trains only the translation's component along the road.
Not in the paper (loss=paper leaves it at 0), and off by default: on the training drives, where the
Pose-CNN's yaw is about 1 degree off, the yaw search does not mend the target, and in the quickstart E_t
improved the depth but did not teach the Pose-CNN the speed (BENCHMARKS.md, issue 9 C).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from kornia.geometry.conversions import axis_angle_to_rotation_matrix

from ..geometry import invert_transform, plane_homography, resize_intrinsics, warp_by_homography
from ..geometry.bev import road_frame
from ..gridmin import parabola_minimum


# Each candidate is one warp of the whole batch: a cap keeps a mistyped resolution from costing minutes a step.
MAX_GRID = 101


# A sweep is trusted with at least this many road pixels at the scored resolution (160x48 for the quickstart's
# 320x96 at downsample 2: about 3 % of it) and a cost that varies by at least this fraction along the grid.
MIN_ROAD_PIXELS = 200
MIN_CONTRAST = 0.02
# The smallest cost the contrast is measured against: a quarter of one 8-bit grey level, so that a road
# without texture (costs at float rounding) is not trusted.
COST_FLOOR = 1e-3


class StepSweep(NamedTuple):
    """best (B,) the refined best length in metres, cost (B, L) the road L1 at each grid length,
    pixels (B,) road pixels scored (inside the source for every length), trusted (B,) bool."""

    best: torch.Tensor
    cost: torch.Tensor
    pixels: torch.Tensor
    trusted: torch.Tensor


def sweep_grids(max_m: float, resolution_m: float, rotation_deg: float, rotation_resolution_deg: float):
    """The sweep's grids from the loss config: lengths 0, resolution_m, ... up to max_m (metres), and rotation
    offsets -rotation_deg .. +rotation_deg in steps of rotation_resolution_deg (None for rotation_deg 0).
    Raises ValueError naming the `loss.step_sweep_*` option that is out of range."""
    for name, value in (("max_m", max_m), ("resolution_m", resolution_m),
                        ("rotation_resolution_deg", rotation_resolution_deg)):
        if not (_is_number(value) and value > 0):
            raise ValueError(f"loss.step_sweep_{name} must be a finite number > 0, got {value!r}")
    if not (_is_number(rotation_deg) and rotation_deg >= 0):
        raise ValueError(f"loss.step_sweep_rotation_deg must be a finite number >= 0, got {rotation_deg!r}")
    count = int(round(max_m / resolution_m))
    if count < 2 or count + 1 > MAX_GRID:
        raise ValueError(f"loss.step_sweep_max_m / loss.step_sweep_resolution_m must give 3 to {MAX_GRID} lengths, "
                         f"got {max_m!r} / {resolution_m!r}")
    lengths = [k * resolution_m for k in range(count + 1)]
    if rotation_deg == 0:
        return lengths, None
    half = int(round(rotation_deg / rotation_resolution_deg))
    if half < 1 or 2 * half + 1 > MAX_GRID:
        raise ValueError("loss.step_sweep_rotation_deg / loss.step_sweep_rotation_resolution_deg must give 3 to "
                         f"{MAX_GRID} offsets, got {rotation_deg!r} / {rotation_resolution_deg!r}")
    return lengths, [k * rotation_resolution_deg for k in range(-half, half + 1)]


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def check_lengths(lengths) -> torch.Tensor:
    """The sweep's grid as a float64 tensor: at least 3 lengths >= 0, evenly spaced, increasing."""
    grid = torch.as_tensor(lengths, dtype=torch.float64).flatten()
    if grid.numel() < 3 or not bool(torch.isfinite(grid).all()) or bool((grid < 0).any()):
        raise ValueError(f"step-sweep lengths must be >= 3 finite lengths >= 0 m, got {lengths!r}")
    steps = grid[1:] - grid[:-1]
    if not bool((steps > 0).all()) or not torch.allclose(steps, steps[0].expand_as(steps), rtol=1e-6, atol=1e-9):
        raise ValueError(f"step-sweep lengths must be evenly spaced and increasing, got {lengths!r}")
    return grid


def sweep_step_length(
    target: torch.Tensor,
    source: torch.Tensor,
    K: torch.Tensor,
    s_R_t: torch.Tensor,
    direction: torch.Tensor,
    normal: torch.Tensor,
    height: torch.Tensor,
    road_mask: torch.Tensor,
    lengths,
    yaw_deg=None,
    downsample: int = 2,
    min_pixels: int = MIN_ROAD_PIXELS,
    min_contrast: float = MIN_CONTRAST,
) -> StepSweep:
    """The road L1 of the target against the source warped by the plane homography, for each length of
    `lengths` (metres) along `direction`; no gradient flows.

    Args:
        target, source: (B, 3, H, W) frames in [0, 1]; K: (B, 3, 3) intrinsics of these images.
        s_R_t: (B, 3, 3) the rotation of T_{t->s} to start from (the Pose-CNN's).
        direction: (B, 3) unit vector u in frame t such that the source camera's centre is at -L u
            (`road_forward`): the candidate T_{t->s} of length L is [R | L R u].
        normal: (B, 3), height: (B,) the plane N^T P + h = 0 in frame t (the Ground-CNN's).
        road_mask: (B, 1, H, W) the target's road mask (0 outside, or for a sample without a mask).
        lengths: the grid, evenly spaced lengths >= 0 in metres.
        yaw_deg: None, or offsets (degrees) of the rotation's yaw, searched at the best length, after which the
            length is swept once more (`cost` is then that last sweep's).
        downsample: score at 1/downsample resolution (area-pooled images and mask, scaled K).
        min_pixels: a sample with fewer road pixels (at the scored resolution) is not trusted.
        min_contrast: nor one whose (max - min) / max cost along the grid is below this (a featureless road).
    """
    if target.dim() != 4 or target.shape[1] != 3:
        raise ValueError(f"target must have shape (B, 3, H, W), got {tuple(target.shape)}")
    b, _, h, w = target.shape
    for name, value, shape in (("source", source, (b, 3, h, w)), ("K", K, (b, 3, 3)), ("s_R_t", s_R_t, (b, 3, 3)),
                               ("direction", direction, (b, 3)), ("normal", normal, (b, 3)), ("height", height, (b,)),
                               ("road_mask", road_mask, (b, 1, h, w))):
        if tuple(value.shape) != shape:
            raise ValueError(f"{name} must have shape {shape}, got {tuple(value.shape)}")
    grid = check_lengths(lengths).to(target.device)
    yaws = _check_offsets(yaw_deg, "yaw")
    if not (isinstance(downsample, int) and downsample >= 1):
        raise ValueError(f"step-sweep downsample must be an integer >= 1, got {downsample!r}")
    with torch.no_grad(), torch.autocast(device_type=target.device.type, enabled=False):
        target, source, mask = target.float(), source.float(), road_mask.float()
        K = K.float()
        if downsample > 1:
            target, source, mask = (F.avg_pool2d(x, downsample) for x in (target, source, mask))
            pooled = tuple(target.shape[-2:])  # the pooled image covers the top-left downsample x pooled pixels
            K = resize_intrinsics(K, tuple(downsample * d for d in pooled), pooled)
        mask = (mask > 0.5).float()
        scorer = _RoadScorer(target, source, mask, K, normal.detach().float(), height.detach().float(),
                             direction.detach().float())
        R = s_R_t.detach().float()
        lengths_t = grid.to(R.dtype)
        cost, pixels = scorer(R.unsqueeze(1), lengths_t.view(1, -1).expand(b, -1))
        if yaws is not None:
            about_y = torch.zeros(yaws.numel(), 3, device=R.device, dtype=R.dtype)
            about_y[:, 1] = yaws.to(device=R.device, dtype=R.dtype)
            Ry = axis_angle_to_rotation_matrix(about_y).unsqueeze(0) @ R.unsqueeze(1)  # (B, P, 3, 3)
            start = lengths_t[cost.argmin(dim=1)]
            yaw_cost, yaw_pixels = scorer(Ry, start.view(-1, 1).expand(-1, Ry.shape[1]))
            R = Ry[torch.arange(b, device=R.device), yaw_cost.argmin(dim=1)]
            cost, last_pixels = scorer(R.unsqueeze(1), lengths_t.view(1, -1).expand(b, -1))
            pixels = torch.minimum(torch.minimum(pixels, yaw_pixels), last_pixels)
        best = parabola_minimum(cost, lengths_t)
        n = lengths_t.numel()
        k = cost.argmin(dim=1)
        top = cost.amax(dim=1)
        contrast = (top - cost.amin(dim=1)) / top.clamp(min=COST_FLOOR)
        trusted = (pixels >= min_pixels) & (k > 0) & (k < n - 1) & (contrast >= min_contrast)
    return StepSweep(best, cost, pixels, trusted)


def _check_offsets(offsets, name: str) -> torch.Tensor | None:
    """A grid of angle offsets in degrees as float64 radians, or None."""
    if offsets is None:
        return None
    grid = torch.as_tensor(offsets, dtype=torch.float64).flatten()
    if grid.numel() < 2 or not bool(torch.isfinite(grid).all()):
        raise ValueError(f"step-sweep {name} offsets must be >= 2 finite angles in degrees, got {offsets!r}")
    return torch.deg2rad(grid)


def road_forward(normal: torch.Tensor, before: bool) -> torch.Tensor:
    """(B, 3) the unit vector u of frame t with the source camera's centre at -L u, for a car that drives a
    length L along the road plane of normal (B, 3): the road's forward axis (geometry.bev.road_frame's e_z),
    kept for an earlier source (it was behind) and negated for a later one. T_{t->s} is then [R | L R u]."""
    if normal.dim() != 2 or normal.shape[1] != 3:
        raise ValueError(f"normal must have shape (B, 3), got {tuple(normal.shape)}")
    n = F.normalize(normal.detach().float(), dim=1)
    _, _, forward = road_frame(n, torch.ones_like(n[:, 0]))  # the axes do not depend on the height
    return forward if before else -forward


class _RoadScorer:
    """The road L1 of a target/source pair for candidate motions: rotations Rs (B, N or 1, 3, 3) and lengths
    (B, N), each the pose [R | L R u]. Returns costs (B, N) over the road pixels that every candidate maps
    inside the source, and their count (B,)."""

    def __init__(self, target, source, mask, K, normal, height, direction):
        self.target, self.source, self.mask, self.K = target, source, mask, K
        self.normal, self.height, self.direction = normal, height, direction

    def __call__(self, Rs: torch.Tensor, lengths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        b, n = lengths.shape
        Rs = Rs.expand(b, n, 3, 3)
        Ts = torch.eye(4, dtype=Rs.dtype, device=Rs.device).repeat(b, n, 1, 1)
        Ts[:, :, :3, :3] = Rs
        Ts[:, :, :3, 3] = (Rs @ self.direction.view(b, 1, 3, 1)).squeeze(-1) * lengths.unsqueeze(-1)
        H = plane_homography(self.K.repeat_interleave(n, 0), Ts.reshape(b * n, 4, 4),
                             self.normal.repeat_interleave(n, 0), self.height.repeat_interleave(n, 0))
        warped, inside = warp_by_homography(self.source.repeat_interleave(n, 0), H)
        shape = (b, n) + tuple(self.target.shape[1:])
        l1 = (warped.view(shape) - self.target.unsqueeze(1)).abs().mean(dim=2)  # (B, N, h, w)
        weight = self.mask[:, 0] * inside.view(b, n, *inside.shape[-2:]).amin(dim=1)  # (B, h, w)
        pixels = weight.sum(dim=(1, 2))
        cost = (l1 * weight.unsqueeze(1)).sum(dim=(2, 3)) / pixels.clamp(min=1.0).unsqueeze(1)
        return cost, pixels


def step_sweep_loss(s_T_t: torch.Tensor, sweep: StepSweep, direction: torch.Tensor, source_before_target: bool) -> torch.Tensor:
    """E_t: the mean over the trusted samples of | t . R u - L* | (metres), with [R | t] = s_T_t (B, 4, 4) and u the
    (B, 3) direction the sweep searched along (`road_forward`); an exact 0 tied to the graph when none is trusted.

    The translation's component along the road, not its length: a length has no sign, and a Pose-CNN that
    starts out driving backwards would have its wrong step lengthened (BENCHMARKS.md, issue 9 C).

    E_t trains the translation alone, never the rotation. The Pose-CNN outputs T_{later->earlier}, and
    s_T_t is its inverse for a source after the target (`PoseNet.transform`), whose translation -R_n^T t_n
    carries the network's rotation R_n: t . sg(R) u would pass that rotation a gradient, pulling the yaw to
    align the lateral step with the road. (Runs with E_t hardly turn, yaw gain about 0, with this form or
    that one: BENCHMARKS.md, issue 9 D.) So for such a source the same value is taken as -t_n . u, with t_n the
    translation of t_T_s = inv(s_T_t), which is the network's own output: R(w) R(w)^T t_n = t_n for every
    axis-angle w, so no gradient reaches w.
    """
    if source_before_target:
        road = (s_T_t[:, :3, :3].detach() @ direction.detach().to(s_T_t.dtype).unsqueeze(-1)).squeeze(-1)
        along = (s_T_t[:, :3, 3] * road).sum(dim=1)
    else:
        own = invert_transform(s_T_t)[:, :3, 3]
        along = -(own * direction.detach().to(own.dtype)).sum(dim=1)
    w = sweep.trusted.to(along.dtype)
    return ((along - sweep.best.to(along.dtype)).abs() * w).sum() / w.sum().clamp(min=1.0)
