"""E_v, the vertical-structure term on the Ground-CNN (this project's addition, not in the paper).

Each training frame's walls, poles and trunks give the world's up direction in its camera
(geometry.verticals: their vanishing point, found with no ground truth). On flat ground that is the
road plane's normal, so it is a self-supervised label for the Ground-CNN's normal, one the photometric
and homography terms cannot give while the Pose-CNN's errors move the road's pixels more than the
plane's tilt does (BENCHMARKS.md, issue 9 B). E_v is the mean over labelled frames of
|N_x - V_x| + |N_z - V_z|: about |roll error| + |pitch error| in radians for unit normals near
(0, -1, 0). L1, so that a frame whose label is off (few or misleading segments) pulls no harder than
any other.
"""

from __future__ import annotations

import torch


def vertical_loss(normal: torch.Tensor, label: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """E_v (scalar, radians) for predicted unit normals (B, 3) and labels (B, 3) in the same cameras.

    valid: (B,) bool, the frames with a label (None: all). With none valid the loss is 0 (with a graph).
    """
    if normal.dim() != 2 or normal.shape[1] != 3:
        raise ValueError(f"normal must have shape (B, 3), got {tuple(normal.shape)}")
    if label.shape != normal.shape:
        raise ValueError(f"label must have the normal's shape {tuple(normal.shape)}, got {tuple(label.shape)}")
    if valid is not None and valid.shape != normal.shape[:1]:
        raise ValueError(f"valid must have shape ({normal.shape[0]},), got {tuple(valid.shape)}")
    err = (normal[:, 0] - label[:, 0]).abs() + (normal[:, 2] - label[:, 2]).abs()
    if valid is None:
        return err.mean()
    w = valid.to(err.dtype)
    return (err * w).sum() / w.sum().clamp(min=1.0)
