"""Evaluation: depth (Eigen), visual odometry (KITTI devkit), road homography, ground normal; the OpenCV
baselines (ORB / SIFT + RANSAC, ORB-VO); homography validation pairs; tables and figures; metrics.json."""

from .baselines import HomographyEstimate, OrbVisualOdometry, OrbVOResult, estimate_road_homography, match_features
from .depth import (
    GARG_CROP,
    MAX_DEPTH_M,
    MIN_DEPTH_M,
    DepthMetrics,
    compute_depth_errors,
    eigen_image_errors,
    evaluate_eigen_depth,
    garg_crop_mask,
    resize_prediction,
)
from .ground import fit_plane_ransac, ground_normal_errors, normal_angle_deg, plane_from_calibration, plane_from_depth
from .homography import apply_homography, dense_homography_error, reprojection_error, reprojection_errors, summarise_pair_errors
from .metrics_io import get_metric, read_metrics_json, set_metric, write_metrics_json
from .odometry import (
    PoseFileError,
    align_trajectory,
    chain_relative_poses,
    kitti_odometry_errors,
    read_pose_file,
    umeyama_alignment,
    write_pose_file,
)
from .pairs import HomographyPair, build_homography_pairs, is_evenly_spread, load_pairs, save_pairs, score_on_pairs

__all__ = [
    "GARG_CROP", "MAX_DEPTH_M", "MIN_DEPTH_M", "DepthMetrics", "HomographyEstimate", "HomographyPair",
    "OrbVOResult", "OrbVisualOdometry", "PoseFileError", "align_trajectory", "apply_homography",
    "build_homography_pairs", "chain_relative_poses", "compute_depth_errors", "dense_homography_error",
    "eigen_image_errors", "estimate_road_homography", "evaluate_eigen_depth", "fit_plane_ransac",
    "garg_crop_mask", "get_metric", "ground_normal_errors", "is_evenly_spread", "kitti_odometry_errors",
    "load_pairs", "match_features", "normal_angle_deg", "plane_from_calibration", "plane_from_depth",
    "read_metrics_json", "read_pose_file", "reprojection_error", "reprojection_errors", "resize_prediction",
    "save_pairs", "score_on_pairs", "set_metric", "summarise_pair_errors", "umeyama_alignment", "write_metrics_json",
    "write_pose_file",
]
