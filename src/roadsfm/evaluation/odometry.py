"""Visual-odometry metrics: the KITTI devkit's segment errors (t_err %, r_err deg/100 m), trajectory
alignment (none / scale / 7-DoF Umeyama) and ATE, plus a checked reader for KITTI pose files.

Poses everywhere are camera-to-world of the first frame, `0_T_i` (KITTI pose files), (N, 4, 4) float64.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from roadsfm.atomic import atomic_path

# KITTI devkit (evaluate_odometry.cpp): segment lengths in metres and the step between start frames.
SEGMENT_LENGTHS_M = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
START_FRAME_STEP = 10
# Largest |R^T R - I| entry accepted as a rotation. Pose files keep 6-9 significant digits (errors ~1e-6);
# 1e-3 still catches a scaled or sheared matrix.
ROTATION_TOLERANCE = 1e-3
ALIGN_MODES = ("none", "scale", "7dof")
# A frame pair counts as moving when the camera travels more than this (m): a car waiting at a light turns nothing.
MOVING_STEP_M = 0.2
# Pairs turning by more than this (deg) set the yaw gain: below it the yaw is mostly noise.
YAW_GAIN_MIN_DEG = 0.5


class PoseFileError(ValueError):
    """A pose file or pose array that is not a valid trajectory (the message names the file and line)."""


def _first_non_rigid(poses: np.ndarray, tol: float) -> str | None:
    """Why the first non-rigid pose of (N, 4, 4) `poses` is not rigid, as "pose i ...", or None if all are."""
    finite = np.isfinite(poses).all(axis=(1, 2))
    if not finite.all():
        return f"pose {int(np.flatnonzero(~finite)[0])} holds NaN or inf"
    R = poses[:, :3, :3]
    dev = np.abs(R.transpose(0, 2, 1) @ R - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bottom = np.abs(poses[:, 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1)
    bad = np.flatnonzero((dev > tol) | (det <= 0) | (bottom > 1e-9))
    if not bad.size:
        return None
    i = int(bad[0])
    if bottom[i] > 1e-9:
        return f"pose {i} has a bottom row other than (0, 0, 0, 1)"
    return f"pose {i} is not a rotation (max |R^T R - I| = {dev[i]:.2e}, tolerance {tol:g}; det = {det[i]:.4f})"


def check_rigid(poses: np.ndarray, name: str = "poses", tol: float = ROTATION_TOLERANCE) -> np.ndarray:
    """`poses` (N, 4, 4) or (N, 3, 4) as (N, 4, 4) float64, or PoseFileError naming the first non-rigid pose."""
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] not in ((4, 4), (3, 4)) or len(poses) == 0:
        raise ValueError(f"{name} must have shape (N, 4, 4) or (N, 3, 4) with N > 0, got {poses.shape}")
    if poses.shape[1] == 3:
        full = np.tile(np.eye(4), (poses.shape[0], 1, 1))
        full[:, :3, :] = poses
        poses = full
    why = _first_non_rigid(poses, tol)
    if why:
        raise PoseFileError(f"{name}: {why}")
    return poses


def read_pose_file(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, bool]:
    """Read a KITTI pose file: (poses (N, 4, 4), frame_ids (N,) int, indexed).

    A line holds 12 numbers ([R|t] row by row) or 13 with a leading frame index (kitti-odom-eval's indexed
    format); without indices, line k is frame k. All lines must use the same format. Wrong value counts and
    non-rigid matrices raise PoseFileError naming the file and line.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pose file not found: {path}")
    rows, linenos, ncols = [], [], None
    with open(path) as fh:
        for lineno, line in enumerate(fh, 1):
            parts = line.split()
            if not parts:
                continue
            if len(parts) not in (12, 13):
                raise PoseFileError(f"pose file {path}, line {lineno}: {len(parts)} values, expected 12 (3x4 [R|t]) or 13 (index + 12)")
            if ncols is not None and len(parts) != ncols:
                raise PoseFileError(f"pose file {path}, line {lineno}: {len(parts)} values where earlier lines have {ncols}")
            ncols = len(parts)
            try:
                rows.append([float(x) for x in parts])
                linenos.append(lineno)
            except ValueError as exc:
                raise PoseFileError(f"pose file {path}, line {lineno}: not a number ({exc})") from exc
    if not rows:
        raise PoseFileError(f"pose file {path} holds no poses")
    data = np.asarray(rows, dtype=np.float64)
    indexed = ncols == 13
    if indexed:
        frame_ids = data[:, 0]
        if np.any(frame_ids != np.round(frame_ids)) or np.any(frame_ids < 0):
            raise PoseFileError(f"pose file {path}: the first column must hold non-negative integer frame indices")
        frame_ids = frame_ids.astype(np.int64)
        if np.any(np.diff(frame_ids) <= 0):
            line = linenos[int(np.flatnonzero(np.diff(frame_ids) <= 0)[0]) + 1]
            raise PoseFileError(f"pose file {path}, line {line}: frame indices must increase")
        data = data[:, 1:]
    else:
        frame_ids = np.arange(len(data), dtype=np.int64)
    poses = np.tile(np.eye(4), (len(data), 1, 1))
    poses[:, :3, :] = data.reshape(-1, 3, 4)
    why = _first_non_rigid(poses, ROTATION_TOLERANCE)
    if why:
        index = int(why.split()[1])
        raise PoseFileError(f"pose file {path}, line {linenos[index]}: {why.replace(f'pose {index} ', 'the pose ', 1)}")
    return poses, frame_ids, indexed


def write_pose_file(path: str | os.PathLike, poses: np.ndarray) -> None:
    """Write (N, 4, 4) or (N, 3, 4) camera-to-world poses as a 12-column KITTI pose file (atomic)."""
    poses = check_rigid(poses)
    with atomic_path(path) as tmp:
        np.savetxt(tmp, poses[:, :3, :].reshape(-1, 12), fmt="%.9e")


def umeyama_alignment(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares (R (3, 3), t (3,), c) with dst ~ c R src + t for point sets src, dst (N, 3) (Umeyama 1991)."""
    src, dst = np.asarray(src, dtype=np.float64), np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"src and dst must both be (N, 3), got {src.shape} and {dst.shape}")
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, S, Vt = np.linalg.svd(cov)
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1.0  # a reflection would fit better: take the best proper rotation instead
    R = U @ D @ Vt
    var_s = (xs**2).sum() / len(src)
    c = float(np.trace(np.diag(S) @ D) / var_s) if with_scale and var_s > 0 else 1.0
    t = mu_d - c * R @ mu_s
    return R, t, c


def align_trajectory(gt: np.ndarray, pred: np.ndarray, align: str = "none") -> tuple[np.ndarray, dict]:
    """Predicted poses (N, 4, 4) aligned to gt (N, 4, 4) (same frames, both re-based) and the alignment used.

    "none": unchanged. "scale": translations times s = sum(x_est . x_gt) / sum(x_est . x_est) over all
    positions. "7dof": Umeyama Sim(3) of predicted positions onto GT positions; translations times c, then the
    rigid part (R, t) applied on the left.
    """
    if align not in ALIGN_MODES:
        raise ValueError(f"align must be one of {ALIGN_MODES}, got {align!r}")
    out = pred.copy()
    info: dict = {"scale": 1.0}
    if align == "scale":
        x_est, x_gt = pred[:, :3, 3], gt[:, :3, 3]
        denom = float((x_est * x_est).sum())
        s = float((x_est * x_gt).sum()) / denom if denom > 0 else 1.0
        out[:, :3, 3] *= s
        info["scale"] = s
    elif align == "7dof":
        R, t, c = umeyama_alignment(pred[:, :3, 3], gt[:, :3, 3], with_scale=True)
        out[:, :3, 3] *= c
        A = np.eye(4)
        A[:3, :3], A[:3, 3] = R, t
        out = A @ out
        info.update(scale=c, rotation=R.tolist(), translation=t.tolist())
    return out, info


def trajectory_distances(poses: np.ndarray) -> np.ndarray:
    """Path length d_i (N,) in metres from frame 0 to frame i along the positions of `poses` (N, 4, 4)."""
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def _segment_pairs(dist: np.ndarray, lengths, step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(first, last, length) of every devkit segment: first = 0, step, 2 step, ...; last = first i with
    d_i > d_first + L; segments without such a frame are left out."""
    firsts = np.arange(0, len(dist), step)
    lens = np.asarray(lengths, dtype=np.float64)
    first = np.repeat(firsts, len(lens))
    length = np.tile(lens, len(firsts))
    # dist is non-decreasing, so the first index with d > d_first + L is a right-sided search
    last = np.searchsorted(dist, dist[first] + length, side="right")
    keep = last < len(dist)
    return first[keep], last[keep], length[keep]


def rotation_angle(T: np.ndarray) -> np.ndarray:
    """Angle (N,) in radians of the rotations of T (N, 4, 4) or (N, 3, 3), as the devkit takes it."""
    return np.arccos(np.clip((np.trace(T[:, :3, :3], axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))


def segment_errors(gt: np.ndarray, pred: np.ndarray, available: np.ndarray | None = None,
                   lengths=SEGMENT_LENGTHS_M, step: int = START_FRAME_STEP) -> dict[str, np.ndarray]:
    """Per-segment errors of the KITTI devkit: arrays first, last, length, t (m), r (rad).

    gt, pred: (N, 4, 4) on the same frame indexing; available (N,) bool marks frames the prediction has
    (segments whose first or last frame is missing are skipped, as kitti-odom-eval does).
    """
    dist = trajectory_distances(gt)
    first, last, length = _segment_pairs(dist, lengths, step)
    if available is not None:
        keep = available[first] & available[last]
        first, last, length = first[keep], last[keep], length[keep]
    inv = np.linalg.inv
    delta_gt = inv(gt[first]) @ gt[last]
    delta_pred = inv(pred[first]) @ pred[last]
    E = inv(delta_pred) @ delta_gt
    t = np.linalg.norm(E[:, :3, 3], axis=1)
    return {"first": first, "last": last, "length": length, "t": t, "r": rotation_angle(E)}


def kitti_odometry_errors(gt_poses: np.ndarray, pred_poses: np.ndarray, align: str = "none",
                          pred_frames: np.ndarray | None = None, lengths=SEGMENT_LENGTHS_M,
                          step: int = START_FRAME_STEP) -> dict:
    """KITTI odometry metric of a predicted trajectory against GT.

    Args:
        gt_poses: (N, 4, 4) or (N, 3, 4) GT camera-to-world poses 0_T_i (KITTI pose file), metres.
        pred_poses: (M, 4, 4) or (M, 3, 4) predicted camera-to-world poses.
        align: "none", "scale" or "7dof" (see `align_trajectory`), applied after re-basing both
            trajectories to the first frame the prediction has.
        pred_frames: (M,) GT frame index of each predicted pose (from an indexed pose file, or
            np.arange(M) for a prediction that stops early). None requires M == N.

    Returns a dict: t_err (%), r_err (deg / 100 m), ate (m, RMSE of positions after alignment), segments,
    per_length {L: {t_err, r_err, segments}}, align, scale, frames_evaluated, frames_missing, note.
    Without any segment (a trajectory shorter than the shortest length, or too many frames missing)
    t_err and r_err are None and `note` says why.
    """
    gt = check_rigid(gt_poses, "gt_poses")
    pred = check_rigid(pred_poses, "pred_poses")
    n = len(gt)
    if pred_frames is None:
        if len(pred) != n:
            raise ValueError(f"pred_poses has {len(pred)} poses and gt_poses {n}: pass pred_frames (the GT frame of "
                             "each prediction) to evaluate a partial prediction")
        pred_frames = np.arange(n)
    pred_frames = np.asarray(pred_frames, dtype=np.int64)
    if pred_frames.shape != (len(pred),):
        raise ValueError(f"pred_frames must have shape ({len(pred)},), got {pred_frames.shape}")
    if np.any(np.diff(pred_frames) <= 0) or pred_frames.min(initial=0) < 0 or pred_frames.max(initial=0) >= n:
        raise ValueError(f"pred_frames must increase strictly and lie in 0..{n - 1}")

    available = np.zeros(n, dtype=bool)
    available[pred_frames] = True
    # Re-base both to the first frame the prediction has (X_i <- X_0^-1 X_i); GT path lengths are unaffected.
    ref = pred_frames[0]
    gt_rebased = np.linalg.inv(gt[ref]) @ gt
    pred_full = np.tile(np.eye(4), (n, 1, 1))
    pred_full[pred_frames] = np.linalg.inv(pred[0]) @ pred
    aligned, info = align_trajectory(gt_rebased[pred_frames], pred_full[pred_frames], align)
    pred_full[pred_frames] = aligned

    ate = float(np.sqrt(np.mean(np.sum((aligned[:, :3, 3] - gt_rebased[pred_frames, :3, 3]) ** 2, axis=1))))
    seg = segment_errors(gt_rebased, pred_full, available, lengths, step)
    missing = n - len(pred_frames)
    result = {
        "align": align,
        "scale": info["scale"],
        "ate": ate,
        "segments": int(len(seg["t"])),
        "frames_evaluated": int(len(pred_frames)),
        "frames_missing": int(missing),
        "note": (f"prediction covers {len(pred_frames)} of {n} GT frames; segments needing a missing frame are skipped"
                 if missing else None),
        "per_length": {},
    }
    if len(seg["t"]) == 0:
        total = float(trajectory_distances(gt)[-1])
        why = (f"no segment: the GT path is {total:.1f} m, shorter than the shortest segment ({min(lengths):g} m)"
               if total <= min(lengths) else "no segment has both its first and last frame in the prediction")
        result.update(t_err=None, r_err=None, note=why if not missing else f"{result['note']}; {why}")
        return result
    result["t_err"] = float(100.0 * np.mean(seg["t"] / seg["length"]))
    result["r_err"] = float(np.degrees(np.mean(seg["r"] / seg["length"])) * 100.0)
    for L in lengths:
        sel = seg["length"] == L
        result["per_length"][f"{L:g}"] = {
            "t_err": float(100.0 * np.mean(seg["t"][sel] / L)) if sel.any() else None,
            "r_err": float(np.degrees(np.mean(seg["r"][sel] / L)) * 100.0) if sel.any() else None,
            "segments": int(sel.sum()),
        }
    return result


def relative_yaw_deg(rel_R: np.ndarray) -> np.ndarray:
    """Yaw (N,) in degrees of relative rotations rel_R (N, 3, 3), R_i^T R_{i+1}: camera i + 1 against camera i
    about camera i's y axis (positive turning right, camera y down)."""
    return np.degrees(np.arctan2(rel_R[:, 0, 2], rel_R[:, 2, 2]))


def frame_pair_errors(gt_poses: np.ndarray, pred_poses: np.ndarray, min_step_m: float = MOVING_STEP_M) -> dict:
    """Errors of each frame-to-frame motion (the relative pose error), over the GT pairs that move more than
    min_step_m. Unlike t_err, which a rotation drift inflates, these say what each step gets wrong:

    step_scale: median |t_pred| / |t_gt|, the translation's scale (1 is metric);
    rpe_t_m, rpe_r_deg: mean translation (m) and rotation (deg) of inv(rel_pred) rel_gt;
    yaw_gain: least-squares slope of the predicted on the GT yaw over pairs turning by more than
    YAW_GAIN_MIN_DEG (1: the turns are right; below 1 the model under-turns), None without such pairs.
    gt_poses, pred_poses: (N, 4, 4) or (N, 3, 4) camera-to-world poses on the same frames.
    """
    gt = check_rigid(gt_poses, "gt_poses")
    pred = check_rigid(pred_poses, "pred_poses")
    if len(pred) != len(gt) or len(gt) < 2:
        raise ValueError(f"frame_pair_errors needs two trajectories of the same length >= 2, got {len(gt)} and {len(pred)}")
    inv = np.linalg.inv
    rel_gt = inv(gt[:-1]) @ gt[1:]
    rel_pred = inv(pred[:-1]) @ pred[1:]
    step_gt = np.linalg.norm(rel_gt[:, :3, 3], axis=1)
    moving = step_gt > min_step_m
    if not moving.any():
        return {"pairs": 0, "step_scale": None, "rpe_t_m": None, "rpe_r_deg": None, "yaw_gain": None, "turning_pairs": 0}
    rel_gt, rel_pred, step_gt = rel_gt[moving], rel_pred[moving], step_gt[moving]
    E = inv(rel_pred) @ rel_gt
    yaw_gt, yaw_pred = relative_yaw_deg(rel_gt[:, :3, :3]), relative_yaw_deg(rel_pred[:, :3, :3])
    turning = np.abs(yaw_gt) > YAW_GAIN_MIN_DEG
    gain = float((yaw_pred[turning] * yaw_gt[turning]).sum() / (yaw_gt[turning] ** 2).sum()) if turning.any() else None
    return {
        "pairs": int(moving.sum()),
        "step_scale": float(np.median(np.linalg.norm(rel_pred[:, :3, 3], axis=1) / step_gt)),
        "rpe_t_m": float(np.linalg.norm(E[:, :3, 3], axis=1).mean()),
        "rpe_r_deg": float(np.degrees(rotation_angle(E)).mean()),
        "yaw_gain": gain,
        "turning_pairs": int(turning.sum()),
    }


def chain_relative_poses(relative: np.ndarray, direction: str = "prev_T_t") -> np.ndarray:
    """Camera-to-world trajectory (N+1, 4, 4) from N relative motions (N, 4, 4) between consecutive frames.

    direction "prev_T_t": each motion is T_{t->t-1} (maps points of frame t into frame t-1, what the
    Pose-CNN predicts for source -1), so 0_T_t = 0_T_{t-1} @ T_{t->t-1}. "t_T_prev": each is T_{t-1->t}.
    """
    rel = np.asarray(relative, dtype=np.float64)
    if rel.ndim != 3 or rel.shape[1:] != (4, 4):
        raise ValueError(f"relative poses must have shape (N, 4, 4), got {rel.shape}")
    if direction not in ("prev_T_t", "t_T_prev"):
        raise ValueError(f"direction must be 'prev_T_t' or 't_T_prev', got {direction!r}")
    if direction == "t_T_prev":
        rel = np.linalg.inv(rel)
    out = np.empty((len(rel) + 1, 4, 4))
    out[0] = np.eye(4)
    for i, T in enumerate(rel):
        out[i + 1] = out[i] @ T
    return out
