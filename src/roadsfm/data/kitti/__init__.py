"""KITTI readers: calibration, raw drives, odometry sequences, Eigen-protocol GT depth."""

from .calib import (CalibError, FrameCalib, OdometryCalib, RawCalib, read_calib_file, read_frame_calib,
                    read_odometry_calib, read_raw_calib)
from .depth import EIGEN_EXPORT_OFFSET, eigen_gt_depth, project_velodyne, scaled_projection
from .odometry import KittiOdometryLayout, read_planes, read_poses, read_times
from .raw import KittiRawLayout

__all__ = [
    "CalibError", "EIGEN_EXPORT_OFFSET", "FrameCalib", "KittiOdometryLayout", "KittiRawLayout", "OdometryCalib",
    "RawCalib", "eigen_gt_depth", "project_velodyne", "read_calib_file", "read_frame_calib", "read_odometry_calib",
    "read_planes", "read_poses", "read_raw_calib", "read_times", "scaled_projection",
]
