"""Road-step odometry: each frame pair's step length read off the road by the homography layer.

The Pose-CNN's step length regresses towards its training drives' mean speed: 1.3x too long on a slow
held-out drive after 2,350 steps, where its rotation is already good (BENCHMARKS.md, issue 9 D). The
homography layer has no parameters, so the road itself can say how far the car went: E_t's sweep
(`losses.step_sweep.sweep_step_length`) scores the road's L1 under the plane homography for each length of a
grid along the road's forward axis, with the Pose-CNN's rotation (its yaw searched at the best length) and the
Ground-CNN's plane, and refines the lowest cost to L*. Here L* replaces the step at inference: the translation
keeps its direction and is scaled so that its component along the road, t . R u, is L*. A pair whose sweep is
not trusted (too few road pixels, a minimum at the grid's end, a flat cost), or whose step along the road is
under MIN_ALONG_M, keeps the Pose-CNN's translation. The rotation is the Pose-CNN's.

Nothing is trained and the networks' outputs are unchanged: this reads them, the two frames and the target's
road mask. The sweep fixes the ratio L / h of the step to the plane's height, so L* is in the units of the height
it is given. The callers give the scale step's metric height s h_t = h_c (losses.scaled_height), the units of the
Pose-CNN's translation and of the metric depth s D_t: with h_t itself, L* came out h_t / h_c short (0.81x for a
model whose h_t had drifted to 1.34 m, BENCHMARKS.md, issue 9 D). It is not in the paper; evaluate.py reports its
trajectory beside the Pose-CNN's (`road_step`).
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from .losses.step_sweep import road_forward, sweep_grids, sweep_step_length

# A step along the road shorter than this (metres) keeps the Pose-CNN's translation: a car standing still has
# no length to scale, and a ratio L* / (t . R u) of a near-zero step would blow up its noise.
MIN_ALONG_M = 0.05


# The sweep's scoring resolution at inference (evaluate.py's `road_step_downsample`, diagnose's
# --road-step-downsample): the working resolution itself. E_t's own 2 (conf/loss step_sweep_downsample, 160x48 at
# the quickstart's 320x96) is a training-time economy: with the true motion and plane it returned the slow steps
# (0.2-0.5 m) of the four held-out worlds 0.890-0.986x long, and 0.983-1.006x at 1 (BENCHMARKS.md, issue 9 D,
# "The road step scored at the working resolution").
INFERENCE_DOWNSAMPLE = 1


def check_downsample(value, name: str) -> int:
    """A scoring downsample factor: an integer >= 1 (a bool is refused), else ValueError naming `name`."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1 (1: the working resolution), got {value!r}")
    return value


def sweep_settings(loss_settings, downsample: int | None = None) -> dict:
    """road_steps' grid arguments from a model's E_t settings (module.LossSettings: conf/loss step_sweep_*);
    None (a model without them): road_steps' own defaults, which are E_t's. downsample: the scoring resolution
    instead of E_t's (INFERENCE_DOWNSAMPLE at inference); None keeps E_t's."""
    s = loss_settings
    grids = {} if s is None else dict(
        max_m=s.step_sweep_max_m, resolution_m=s.step_sweep_resolution_m, rotation_deg=s.step_sweep_rotation_deg,
        rotation_resolution_deg=s.step_sweep_rotation_resolution_deg, downsample=s.step_sweep_downsample)
    if downsample is not None:
        grids["downsample"] = check_downsample(downsample, "the road step's downsample")
    return grids


class RoadSteps(NamedTuple):
    """s_T_t (B, 4, 4) float32 with each used pair's translation scaled to the road's length; used (B,) bool:
    the pairs whose step came from the road; length (B,) L* in metres; along (B,) the Pose-CNN's t . R u."""

    s_T_t: torch.Tensor
    used: torch.Tensor
    length: torch.Tensor
    along: torch.Tensor


def road_steps(
    target: torch.Tensor,
    source: torch.Tensor,
    K: torch.Tensor,
    s_T_t: torch.Tensor,
    normal: torch.Tensor,
    height: torch.Tensor,
    road_mask: torch.Tensor,
    source_before_target: bool = True,
    max_m: float = 3.0,
    resolution_m: float = 0.1,
    rotation_deg: float = 1.0,
    rotation_resolution_deg: float = 0.25,
    downsample: int = 2,
) -> RoadSteps:
    """The Pose-CNN's T_{t->s} with each pair's step length from the road (module docstring).

    target, source: (B, 3, H, W) frames in [0, 1]; K: (B, 3, 3) their intrinsics; s_T_t: (B, 4, 4) the
    Pose-CNN's T_{t->s}; normal (B, 3), height (B,): the Ground-CNN's plane N^T P + h = 0 in frame t, h in the
    units of s_T_t's translation (for a model trained with the scale step, losses.scaled_height: h_c);
    road_mask: (B, 1, H, W) the target's road (zeros for a frame without a mask: its pair keeps its step).
    The grids are E_t's (conf/loss: step_sweep_max_m, ..., step_sweep_downsample; the defaults are its defaults).
    """
    if s_T_t.dim() != 3 or tuple(s_T_t.shape[1:]) != (4, 4):
        raise ValueError(f"s_T_t must have shape (B, 4, 4), got {tuple(s_T_t.shape)}")
    lengths, offsets = sweep_grids(max_m, resolution_m, rotation_deg, rotation_resolution_deg)
    with torch.no_grad():
        T = s_T_t.detach().float()
        R = T[:, :3, :3]
        direction = road_forward(normal, source_before_target)
        along = (T[:, :3, 3] * (R @ direction.unsqueeze(-1)).squeeze(-1)).sum(dim=1)
        sweep = sweep_step_length(target, source, K, R, direction, normal, height, road_mask, lengths,
                                  yaw_deg=offsets, downsample=downsample)
        used = sweep.trusted & (along > MIN_ALONG_M)
        scale = torch.where(used, sweep.best / along.clamp(min=MIN_ALONG_M), torch.ones_like(along))
        out = T.clone()
        out[:, :3, 3] = T[:, :3, 3] * scale.unsqueeze(-1)
    return RoadSteps(out, used, sweep.best, along)
