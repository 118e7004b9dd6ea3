"""Ground-truth depth from a velodyne scan, as the Eigen protocol (Monodepth2's GT export) computes it.

Points are projected with P_rect_02 @ R_rect_00 @ velo_to_cam, only forward points (velodyne x >= 0) are
kept, pixel indices are round(p / z) - 1 (the export's MATLAB-style offset), points outside the image are
dropped, and where several points land on one pixel the nearest one wins.
"""

from __future__ import annotations

import numpy as np

from ...geometry.camera import crop_intrinsics, resize_intrinsics
from .calib import RawCalib

# The Eigen export subtracts 1 after rounding (a leftover of MATLAB's 1-based indices). Evaluation against
# the published protocol needs it; the project's own pixel convention (centre of the top-left pixel at 0)
# corresponds to an offset of 0.
EIGEN_EXPORT_OFFSET = 1


def project_velodyne(points: np.ndarray, velo_to_image: np.ndarray, image_size: tuple[int, int],
                     offset: int = EIGEN_EXPORT_OFFSET) -> np.ndarray:
    """Sparse depth map (H, W) float32 in metres, 0 = no point, from a scan `points` (N, >=3).

    velo_to_image: (3, 4) projection from the velodyne frame to homogeneous pixels. offset: subtracted from
    the rounded pixel coordinates (1 reproduces the Eigen export, 0 the project's pixel-centre convention).
    Ties between points on one pixel go to the smallest depth. Rounding is numpy's (half to even), as the export.
    """
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] < 3:
        raise ValueError(f"points must be (N, 3) or (N, 4), got {points.shape}")
    velo_to_image = np.asarray(velo_to_image, dtype=np.float64)
    if velo_to_image.shape != (3, 4):
        raise ValueError(f"velo_to_image must be (3, 4), got {velo_to_image.shape}")
    h, w = image_size
    pts = points[points[:, 0] >= 0, :3].astype(np.float64)
    proj = pts @ velo_to_image[:, :3].T + velo_to_image[:, 3]
    z = proj[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(proj[:, 0] / z) - offset
        v = np.round(proj[:, 1] / z) - offset
    inside = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (v >= 0) & (u < w) & (v < h)
    u, v, z = u[inside].astype(np.int64), v[inside].astype(np.int64), z[inside]
    depth = np.full(h * w, np.inf)
    # nearest point wins: an unbuffered minimum over all points hitting the same pixel
    np.minimum.at(depth, v * w + u, z)
    depth[~np.isfinite(depth)] = 0.0
    # points behind the camera (0 <= x_velo but z <= 0, a few cm band) count as no depth, as in the export
    depth[depth < 0] = 0.0
    return depth.reshape(h, w).astype(np.float32)


def scaled_projection(calib: RawCalib, native_size: tuple[int, int], size: tuple[int, int],
                      crop: tuple[int, int] = (0, 0)) -> np.ndarray:
    """(3, 4) velodyne -> pixel projection for the image cropped by crop=(left, top) and resized from the
    (cropped) native size (H0, W0) to size (H, W): K' K^-1 P_rect R_rect_00 velo_to_cam."""
    K = calib.K
    K2 = resize_intrinsics(crop_intrinsics(K, crop[0], crop[1]), native_size, size)
    return K2 @ np.linalg.inv(K) @ calib.velo_to_image()


def eigen_gt_depth(calib: RawCalib, points: np.ndarray, image_size: tuple[int, int] | None = None) -> np.ndarray:
    """Eigen-protocol GT depth (H, W) at the camera's native size (S_rect unless image_size is given)."""
    return project_velodyne(points, calib.velo_to_image(), image_size or calib.image_size, EIGEN_EXPORT_OFFSET)
