"""Rigid transforms: pose vectors, inversion, KITTI pose rows.

`s_T_t` (4x4) maps a point from camera frame t into camera frame s: P_s = R P_t + t.
"""

from __future__ import annotations

import numpy as np
import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix


def _check_transform(T: torch.Tensor, name: str) -> None:
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"{name} must have shape (..., 4, 4), got {tuple(T.shape)}")


def make_transform(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """[R | t] as (..., 4, 4) from R (..., 3, 3) and t (..., 3)."""
    if R.shape[-2:] != (3, 3) or t.shape[-1] != 3 or R.shape[:-2] != t.shape[:-1]:
        raise ValueError(f"R must be (..., 3, 3) and t (..., 3) with equal batch shapes, got {tuple(R.shape)}, {tuple(t.shape)}")
    bottom = torch.zeros(*R.shape[:-2], 1, 4, dtype=R.dtype, device=R.device)
    bottom[..., 0, 3] = 1.0
    return torch.cat([torch.cat([R, t.unsqueeze(-1)], dim=-1), bottom], dim=-2)


def invert_transform(T: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid (..., 4, 4) transforms: [R^T | -R^T t]."""
    _check_transform(T, "T")
    R = T[..., :3, :3].transpose(-1, -2)
    t = -(R @ T[..., :3, 3:4]).squeeze(-1)
    return make_transform(R, t)


def pose_vec_to_transform(axis_angle: torch.Tensor, translation: torch.Tensor, invert: bool = False) -> torch.Tensor:
    """4x4 transform from an axis-angle rotation (B, 3) in radians and a translation (B, 3).

    invert=False gives [R | t]; invert=True gives its inverse, which is how the
    Pose-CNN's output for a pair fed in temporal order becomes T_{t->s} for s < t.
    """
    if axis_angle.shape[-1] != 3 or translation.shape != axis_angle.shape:
        raise ValueError(
            f"axis_angle and translation must both be (..., 3), got {tuple(axis_angle.shape)} and {tuple(translation.shape)}"
        )
    T = make_transform(axis_angle_to_rotation_matrix(axis_angle), translation)
    return invert_transform(T) if invert else T


def relative_transform(world_T_t, world_T_s):
    """T_{t->s} = inv(world_T_s) @ world_T_t for (..., 4, 4) camera-to-world poses (numpy or torch)."""
    if isinstance(world_T_t, torch.Tensor):
        return torch.linalg.solve(world_T_s, world_T_t)
    return np.linalg.solve(world_T_s, world_T_t)


def kitti_rows_to_matrices(rows: np.ndarray) -> np.ndarray:
    """KITTI pose rows (N, 12), [R|t] row by row, to (N, 4, 4) matrices."""
    rows = np.asarray(rows, dtype=np.float64)
    if rows.ndim != 2 or rows.shape[1] != 12:
        raise ValueError(f"KITTI pose rows must have shape (N, 12), got {rows.shape}")
    out = np.tile(np.eye(4), (rows.shape[0], 1, 1))
    out[:, :3, :] = rows.reshape(-1, 3, 4)
    return out


def matrices_to_kitti_rows(T: np.ndarray) -> np.ndarray:
    """(N, 4, 4) (or (N, 3, 4)) matrices to KITTI pose rows (N, 12)."""
    T = np.asarray(T, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] not in ((4, 4), (3, 4)):
        raise ValueError(f"poses must have shape (N, 4, 4) or (N, 3, 4), got {T.shape}")
    return T[:, :3, :].reshape(-1, 12)


def rotation_angle(R) -> np.ndarray | torch.Tensor:
    """Rotation angle in radians of (..., 3, 3) rotations, arccos((trace - 1) / 2) clipped to [-1, 1]."""
    if isinstance(R, torch.Tensor):
        tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
        return torch.arccos(torch.clamp((tr - 1) / 2, -1.0, 1.0))
    R = np.asarray(R)
    tr = np.trace(R, axis1=-2, axis2=-1)
    return np.arccos(np.clip((tr - 1) / 2, -1.0, 1.0))
