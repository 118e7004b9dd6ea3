"""Evaluation: depth (Eigen), visual odometry (KITTI devkit), road homography, ground normal; the OpenCV
baselines (ORB / SIFT + RANSAC, ORB-VO); homography validation pairs; tables and figures; metrics.json.

Names are imported lazily, as in roadsfm.data, so that the LightningModule's validation metrics can use the
depth scorer without pulling in OpenCV, matplotlib or the KITTI readers.
"""

from importlib import import_module

_EXPORTS = {
    "HomographyEstimate": "baselines", "OrbVisualOdometry": "baselines", "OrbVOResult": "baselines",
    "estimate_road_homography": "baselines", "match_features": "baselines",
    "GARG_CROP": "depth", "MAX_DEPTH_M": "depth", "MIN_DEPTH_M": "depth", "compute_depth_errors": "depth",
    "eigen_errors_by_mode": "depth", "eigen_image_errors": "depth", "evaluate_eigen_depth": "depth",
    "garg_crop_mask": "depth", "resize_prediction": "depth",
    "fit_plane_ransac": "ground", "ground_normal_errors": "ground", "normal_angle_deg": "ground",
    "plane_from_calibration": "ground", "plane_from_depth": "ground",
    "apply_homography": "homography", "dense_homography_error": "homography", "reprojection_error": "homography",
    "reprojection_errors": "homography", "summarise_pair_errors": "homography",
    "get_metric": "metrics_io", "read_metrics_json": "metrics_io", "set_metric": "metrics_io",
    "write_metrics_json": "metrics_io",
    "PoseFileError": "odometry", "align_trajectory": "odometry", "chain_relative_poses": "odometry",
    "kitti_odometry_errors": "odometry", "read_pose_file": "odometry", "umeyama_alignment": "odometry",
    "write_pose_file": "odometry",
    "HomographyPair": "pairs", "build_homography_pairs": "pairs", "is_evenly_spread": "pairs", "load_pairs": "pairs",
    "save_pairs": "pairs", "score_on_pairs": "pairs",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
