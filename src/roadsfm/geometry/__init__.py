"""Frames, pixels, poses, planes and warps: the project's one convention (docs/DESIGN.md)."""

from .camera import crop_intrinsics, flip_intrinsics, invert_intrinsics, kitti_like_intrinsics, resize_intrinsics
from .plane import TILTS, ground_plane_from_residuals, plane_depth, plane_homography, rotation_x, rotation_z, tilt_normals
from .pose import (
    invert_transform,
    kitti_rows_to_matrices,
    make_transform,
    matrices_to_kitti_rows,
    pose_vec_to_transform,
    relative_transform,
    rotation_angle,
)
from .warp import ALIGN_CORNERS, backproject, pixel_grid, pixels_to_grid, project, sample_image, warp_by_depth, warp_by_depths, warp_by_homography

__all__ = [
    "ALIGN_CORNERS",
    "TILTS",
    "backproject",
    "crop_intrinsics",
    "flip_intrinsics",
    "ground_plane_from_residuals",
    "invert_intrinsics",
    "invert_transform",
    "kitti_like_intrinsics",
    "kitti_rows_to_matrices",
    "make_transform",
    "matrices_to_kitti_rows",
    "pixel_grid",
    "pixels_to_grid",
    "plane_depth",
    "plane_homography",
    "pose_vec_to_transform",
    "project",
    "relative_transform",
    "resize_intrinsics",
    "rotation_angle",
    "rotation_x",
    "rotation_z",
    "sample_image",
    "tilt_normals",
    "warp_by_depth",
    "warp_by_depths",
    "warp_by_homography",
]
