"""A car's motion prior on the Pose-CNN: it does not slide sideways (this project's addition, not in the paper).

A car on the road moves along its heading (a nonholonomic constraint). Between two frames it follows a
near-circular arc, whose chord makes half the yaw angle with the heading, so for any T_{t->s} with yaw
psi (the rotation about the camera's y axis) and translation t, t_x = t_z tan(psi / 2). On the
synthetic world's exact poses this holds to 0.3 mm a frame (residual sd; t_x itself has an sd of 4.6 mm).

Without it the Pose-CNN can trade yaw for a sideways translation (a bias that shifts the focus of
expansion). On the synthetic world E_l removes that bias, but it did not change depth, VO or the
road's roll beside a control run (BENCHMARKS.md, issue 9 B), so it is off by default. It assumes
the camera looks along the car's heading (no mounting yaw), as the calibrated prior (a level
camera, METHOD.md) does.
"""

from __future__ import annotations

import torch


def lateral_residual(s_T_t: torch.Tensor) -> torch.Tensor:
    """t_x - t_z tan(psi / 2) in metres, shape (...), for transforms T_{t->s} (..., 4, 4)."""
    if s_T_t.shape[-2:] != (4, 4):
        raise ValueError(f"s_T_t must have shape (..., 4, 4), got {tuple(s_T_t.shape)}")
    R, t = s_T_t[..., :3, :3], s_T_t[..., :3, 3]
    yaw = torch.atan2(R[..., 0, 2], R[..., 2, 2])
    return t[..., 0] - t[..., 2] * torch.tan(0.5 * yaw)


def lateral_motion_loss(s_T_t: torch.Tensor) -> torch.Tensor:
    """E_l: the mean |t_x - t_z tan(psi / 2)| (metres) over every transform of the batch, (B, S, 4, 4) or (B, 4, 4)."""
    return lateral_residual(s_T_t).abs().mean()
