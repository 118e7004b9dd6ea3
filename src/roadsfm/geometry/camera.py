"""Pinhole intrinsics under the project's one pixel convention.

Pixel (u, v) is measured with the centre of the top-left pixel at (0, 0), as in
OpenCV, KITTI's calibration files and kornia. Resizing maps pixel *edges* by the
scale factor (METHOD.md), so centres move as u' = (u + 0.5) * W / W0 - 0.5.
Every function accepts numpy arrays or torch tensors of shape (..., 3, 3).
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import torch

Array = TypeVar("Array", np.ndarray, torch.Tensor)


def _check_intrinsics(K, name: str = "K") -> None:
    if K.shape[-2:] != (3, 3):
        raise ValueError(f"{name} must have shape (..., 3, 3), got {tuple(K.shape)}")


def _copy(K: Array) -> Array:
    return K.clone() if isinstance(K, torch.Tensor) else np.array(K, dtype=np.float64 if K.dtype.kind != "f" else K.dtype)


def resize_intrinsics(K: Array, src_size: tuple[int, int], dst_size: tuple[int, int]) -> Array:
    """Intrinsics of an image resized from src_size=(H0, W0) to dst_size=(H, W).

    fx' = fx W/W0, cx' = (cx + 0.5) W/W0 - 0.5 (likewise fy, cy with H/H0).

    >>> K = np.array([[100., 0, 63.5], [0, 100., 31.5], [0, 0, 1]])
    >>> resize_intrinsics(K, (64, 128), (32, 64))[0]
    array([50. ,  0. , 31.5])
    """
    _check_intrinsics(K)
    (h0, w0), (h, w) = src_size, dst_size
    if min(h0, w0, h, w) <= 0:
        raise ValueError(f"image sizes must be positive, got src_size={src_size}, dst_size={dst_size}")
    sx, sy = w / w0, h / h0
    out = _copy(K)
    out[..., 0, 0] = K[..., 0, 0] * sx
    out[..., 0, 1] = K[..., 0, 1] * sx
    out[..., 0, 2] = (K[..., 0, 2] + 0.5) * sx - 0.5
    out[..., 1, 1] = K[..., 1, 1] * sy
    out[..., 1, 2] = (K[..., 1, 2] + 0.5) * sy - 0.5
    return out


def crop_intrinsics(K: Array, left: float, top: float) -> Array:
    """Intrinsics after cutting `left` columns and `top` rows off the image."""
    _check_intrinsics(K)
    out = _copy(K)
    out[..., 0, 2] = K[..., 0, 2] - left
    out[..., 1, 2] = K[..., 1, 2] - top
    return out


def flip_intrinsics(K: Array, width: int) -> Array:
    """Intrinsics of the horizontally mirrored image (u -> W - 1 - u).

    The mirrored camera is a reflection, so fx keeps its sign only because the
    3D points are mirrored too (x -> -x); this is what a horizontally flipped
    training sample needs.
    """
    _check_intrinsics(K)
    out = _copy(K)
    out[..., 0, 2] = (width - 1) - K[..., 0, 2]
    out[..., 0, 1] = -K[..., 0, 1]
    return out


def invert_intrinsics(K: Array) -> Array:
    """Inverse of (batched) intrinsics, in closed form (exact for upper-triangular K)."""
    _check_intrinsics(K)
    if isinstance(K, torch.Tensor):
        return torch.linalg.inv(K)
    return np.linalg.inv(K)


def kitti_like_intrinsics(width: int, height: int, fx_factor: float = 0.58, fy_factor: float = 1.92) -> np.ndarray:
    """A KITTI-shaped camera at (width, height): fx = 0.58 W, fy = 1.92 H, principal point at the centre.

    The factors are KITTI's (Monodepth2 normalises its K to fx/W = 0.58, fy/H = 1.92).
    """
    return np.array(
        [[fx_factor * width, 0.0, (width - 1) / 2.0], [0.0, fy_factor * height, (height - 1) / 2.0], [0.0, 0.0, 1.0]]
    )
