"""Ground-normal evaluation: the angle between predicted and GT normals, and GT planes from a RANSAC fit to
GT-depth road points (frames with inlier ratio below 0.6 discarded) or from KITTI road-benchmark calibration.

Plane convention (METHOD.md): N^T P + h = 0 in the camera frame, N unit and pointing up, h > 0.
"""

from __future__ import annotations

import os

import numpy as np
import torch

from ..geometry import backproject, invert_intrinsics, tilt_normals

# The paper (Sec. 4): frames whose RANSAC road plane has an inlier ratio below 0.6 are not planar enough.
MIN_INLIER_RATIO = 0.6
# RANSAC point-to-plane inlier distance in metres: KITTI velodyne range noise is about 2 cm, road camber and
# small bumps add a few more (our choice, no number in the paper).
PLANE_INLIER_THRESHOLD_M = 0.05
RANSAC_ITERATIONS = 200
# Fewest road points a plane is fitted from.
MIN_PLANE_POINTS = 30


def normal_angle_deg(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Angle in degrees (N,) between normals pred (N, 3) and gt (N, 3) (normalised first), arccos of the
    clipped dot product."""
    pred, gt = np.asarray(pred, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    if pred.ndim == 1:
        pred = pred[None]
    if gt.ndim == 1:
        gt = gt[None]
    if pred.shape[-1] != 3 or gt.shape[-1] != 3 or pred.shape != gt.shape:
        raise ValueError(f"pred and gt must both be (N, 3), got {pred.shape} and {gt.shape}")
    pred = pred / np.linalg.norm(pred, axis=1, keepdims=True)
    gt = gt / np.linalg.norm(gt, axis=1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(pred * gt, axis=1), -1.0, 1.0)))


def normal_tilts_deg(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pitch and roll (N,) in degrees of up-pointing normals (N, 3): pitch = atan2(N_z, -N_y), the tilt
    towards the optical axis; roll = atan2(N_x, -N_y), the tilt towards the camera's right. A level camera
    over flat ground, N = (0, -1, 0), has both at 0."""
    normals = np.asarray(normals, dtype=np.float64)
    if normals.ndim != 2 or normals.shape[1] != 3:
        raise ValueError(f"normals must be (N, 3), got {normals.shape}")
    return (np.degrees(np.arctan2(normals[:, 2], -normals[:, 1])),
            np.degrees(np.arctan2(normals[:, 0], -normals[:, 1])))


def _tilt_errors(pred: np.ndarray, gt: np.ndarray) -> dict:
    """How one tilt angle (N,) degrees follows the truth: bias (mean of pred - gt), rmse, error_std (the
    standard deviation of pred - gt: the per-frame error once the constant offset is taken out, so that
    rmse^2 = bias^2 + error_std^2), the spread of each, and their correlation (None where either is constant)."""
    pred_std, gt_std = float(pred.std()), float(gt.std())
    corr = float(np.corrcoef(pred, gt)[0, 1]) if len(pred) > 1 and pred_std > 0 and gt_std > 0 else None
    return {"bias_deg": float((pred - gt).mean()), "rmse_deg": float(np.sqrt(((pred - gt) ** 2).mean())),
            "error_std_deg": float((pred - gt).std()), "pred_std_deg": pred_std, "gt_std_deg": gt_std, "corr": corr}


def ground_normal_errors(pred_normals: np.ndarray, gt_normals: np.ndarray, valid: np.ndarray | None = None) -> dict:
    """{mean_deg, median_deg, frames, offset_removed_mean_deg, pitch, roll} over frames (N, 3) where `valid`
    (N,) bool (default: all, and any frame whose GT normal holds NaN is left out). pitch and roll
    (normal_tilts_deg) split the error into its two tilts: {bias_deg, rmse_deg, error_std_deg, pred_std_deg,
    gt_std_deg, corr} each, which tells a constant offset from the prior (bias) from per-frame tracking
    (error_std, corr, spread). offset_removed_mean_deg is the mean angle once the predictions are turned back
    by both biases: the error a calibration of the constant offset would leave."""
    pred_normals, gt_normals = np.asarray(pred_normals, dtype=np.float64), np.asarray(gt_normals, dtype=np.float64)
    if pred_normals.shape != gt_normals.shape or pred_normals.ndim != 2 or pred_normals.shape[1] != 3:
        raise ValueError(f"pred_normals and gt_normals must both be (N, 3), got {pred_normals.shape}, {gt_normals.shape}")
    keep = np.isfinite(gt_normals).all(axis=1)
    if valid is not None:
        keep &= np.asarray(valid, dtype=bool)
    if not keep.any():
        return {"mean_deg": None, "median_deg": None, "frames": 0, "offset_removed_mean_deg": None, "pitch": None, "roll": None}
    angles = normal_angle_deg(pred_normals[keep], gt_normals[keep])
    (pred_pitch, pred_roll), (gt_pitch, gt_roll) = normal_tilts_deg(pred_normals[keep]), normal_tilts_deg(gt_normals[keep])
    pitch, roll = _tilt_errors(pred_pitch, gt_pitch), _tilt_errors(pred_roll, gt_roll)
    # the same normals turned back by their constant offsets: what per-frame tracking alone leaves
    aligned = torch.from_numpy(pred_normals[keep])
    aligned = tilt_normals(tilt_normals(aligned, -roll["bias_deg"], "roll"), -pitch["bias_deg"], "pitch").numpy()
    return {"mean_deg": float(angles.mean()), "median_deg": float(np.median(angles)), "frames": int(keep.sum()),
            "offset_removed_mean_deg": float(normal_angle_deg(aligned, gt_normals[keep]).mean()),
            "pitch": pitch, "roll": roll}


def _plane_through(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane (N, h) through points (M, 3): N the smallest singular vector, oriented so h > 0."""
    centre = points.mean(axis=0)
    _, _, Vt = np.linalg.svd(points - centre, full_matrices=False)
    n = Vt[-1]
    h = -float(n @ centre)
    if h < 0:  # the camera (origin) lies on the N side of the road: N points up, h > 0
        n, h = -n, -h
    return n, h


def fit_plane_ransac(points: np.ndarray, threshold: float = PLANE_INLIER_THRESHOLD_M, iterations: int = RANSAC_ITERATIONS,
                     seed: int = 0) -> tuple[np.ndarray, float, float]:
    """RANSAC plane of 3D points (M, 3) in the camera frame: (N (3,), h, inlier ratio).

    Three-point hypotheses, scored by the count within `threshold` metres, all scored in one batch; the best
    is refined by least squares on its inliers. N is oriented so that h > 0 (camera above the plane).
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (M, 3), got {points.shape}")
    if len(points) < MIN_PLANE_POINTS:
        raise ValueError(f"need at least {MIN_PLANE_POINTS} points to fit a plane, got {len(points)}")
    rng = np.random.default_rng(seed)
    idx = np.stack([rng.choice(len(points), 3, replace=False) for _ in range(iterations)])
    a, b, c = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-9
    normals, a = normals[ok] / norms[ok, None], a[ok]
    offsets = -np.sum(normals * a, axis=1)
    dist = np.abs(points @ normals.T + offsets)  # (M, hypotheses)
    counts = (dist < threshold).sum(axis=0)
    best = int(np.argmax(counts))
    inliers = dist[:, best] < threshold
    n, h = _plane_through(points[inliers])
    # the refit can move the inlier set; report the ratio of the final plane
    ratio = float(np.mean(np.abs(points @ n + h) < threshold))
    return n, h, ratio


def plane_from_depth(depth: np.ndarray, road_mask: np.ndarray, K: np.ndarray, min_inlier_ratio: float = MIN_INLIER_RATIO,
                     threshold: float = PLANE_INLIER_THRESHOLD_M, seed: int = 0) -> tuple[np.ndarray, float] | None:
    """GT road plane (N (3,), h) of one frame from GT depth (H, W) metres (0 = none), road mask (H, W) and
    K (3, 3) at that resolution; None (frame discarded) when too few road points or the inlier ratio is
    below min_inlier_ratio."""
    depth = np.asarray(depth, dtype=np.float64)
    road_mask = np.asarray(road_mask, dtype=bool)
    if depth.ndim != 2 or road_mask.shape != depth.shape:
        raise ValueError(f"depth and road_mask must be (H, W) of equal shape, got {depth.shape} and {road_mask.shape}")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must have shape (3, 3), got {K.shape}")
    # back-projection through the geometry package, the project's one pixel convention
    inv_K = torch.as_tensor(invert_intrinsics(K))[None]
    pts = backproject(torch.as_tensor(depth)[None, None], inv_K)[0].reshape(3, -1).T.numpy()
    sel = (road_mask & (depth > 0)).reshape(-1)
    if sel.sum() < MIN_PLANE_POINTS:
        return None
    n, h, ratio = fit_plane_ransac(pts[sel], threshold, seed=seed)
    return (n, h) if ratio >= min_inlier_ratio else None


def plane_from_calibration(calib_path: str | os.PathLike) -> tuple[np.ndarray, float]:
    """GT road plane (N (3,), h) in the rectified camera frame from a KITTI road-benchmark calib file's
    Tr_cam_to_road (data.kitti.calib.FrameCalib.road_plane)."""
    from ..data.kitti.calib import read_frame_calib  # KITTI's reader only where a calibration file is read

    return read_frame_calib(calib_path).road_plane()
