"""Why a trained Ground-CNN sits where it does: which ego-motion errors move the road homography loss's
optimum off the true plane, and how much the plane in the camera frame varies along a trajectory.

`python -m roadsfm.evaluation.diagnose plane CKPT [overrides]` loads a checkpoint and, on validation batches
with GT poses and planes (the synthetic world), prints the Pose-CNN's errors, the Ground-CNN's offsets and the
homography loss over pitch (or roll) offsets of the true plane under the true pose, the predicted pose, and
mixes of the two (one error at a time), and under the road-step pose (`--sources ... road_step`: the Pose-CNN's
rotation with the step length the road gives through the Ground-CNN's plane). `... trajectory POSES.txt ...` prints the pitch of the road ahead in the camera frame along
KITTI-format trajectories (KITTI's GT or a synthetic world's), the spread a Ground-CNN has to track, and how
much the drives turn (the per-frame yaw a Pose-CNN has to learn).
`... homography CKPT [overrides]` splits a checkpoint's road homography error on evaluate.py's synthetic
test sequences into its plane, rotation and translation parts (homography_error_budget).
`... yaw CKPT [overrides]` scans the photometric loss over the ego-motion's yaw on straight pairs and turns, under
the predicted and the true pose and depth: whether the loss or the Pose-CNN puts a yaw bias where it is.
`... readout CKPT --fit WORLD --test WORLD [WORLD ...]` asks how well the Ground-CNN's pooled features carry
each frame's true pitch and roll on new roads (evaluation/readout.py).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix, rotation_matrix_to_axis_angle

from ..atomic import atomic_write_text
from ..geometry import TILTS, plane_homography, pose_vec_to_transform, tilt_normals
from ..geometry.pose import relative_transform
from ..gridmin import parabola_minimum
from ..losses import homography_loss, road_depth_loss, scaled_height
from ..road_step import INFERENCE_DOWNSAMPLE, road_steps, sweep_settings
from . import readout
from .ground import ground_normal_errors, normal_angle_deg, normal_tilts_deg
from .homography import dense_homography_error
from .odometry import MOVING_STEP_M, read_pose_file, relative_yaw_deg, trajectory_distances

# Where the ego-motion of a mixed pose comes from: the truth, the Pose-CNN, or the truth with one part of
# the Pose-CNN's error put in (its whole rotation, its rotation error about one camera axis, its whole
# translation, its translation direction at the true length, or its translation length along the true direction).
POSE_SOURCES = ("true", "predicted", "rotation", "rotation_x", "rotation_y", "rotation_z", "translation", "direction", "length")
# The plane diagnosis's sources: the mixes above and "road_step", the Pose-CNN's transform with each pair's step
# length read off the road through the Ground-CNN's plane (roadsfm.road_step: evaluate.py's road-step odometry).
PLANE_SOURCES = POSE_SOURCES + ("road_step",)
# Tilt offsets of the plane (degrees) scanned by default: the Ground-CNN's pitch biases seen so far are 0.5-2.7 deg.
DEFAULT_OFFSETS_DEG = tuple(np.round(np.arange(-1.5, 2.51, 0.25), 2).tolist())
# The stretch of road ahead whose slope stands for the plane a camera sees (metres along the path): KITTI's
# lowest image row meets the road about 6 m ahead, and beyond 25 m the road covers few pixels.
ROAD_AHEAD_M = (5.0, 25.0)


def _check_T(T: torch.Tensor, name: str) -> None:
    if T.dim() != 3 or T.shape[1:] != (4, 4):
        raise ValueError(f"{name} must have shape (B, 4, 4), got {tuple(T.shape)}")


def rotation_errors_deg(pred_T: torch.Tensor, gt_T: torch.Tensor) -> torch.Tensor:
    """Rotation error (B, 3) in degrees: the axis-angle vector of R_pred R_gt^T, components about the
    camera's x (pitch), y (yaw) and z (roll) axes. pred_T, gt_T: (B, 4, 4) T_{t->s}."""
    _check_T(pred_T, "pred_T")
    _check_T(gt_T, "gt_T")
    R = pred_T[:, :3, :3].double() @ gt_T[:, :3, :3].double().transpose(1, 2)
    return torch.rad2deg(rotation_matrix_to_axis_angle(R)).to(pred_T.dtype)


def mixed_pose(pred_T: torch.Tensor, gt_T: torch.Tensor, source: str) -> torch.Tensor:
    """T_{t->s} (B, 4, 4) with the ego-motion part named by `source` (POSE_SOURCES) from the Pose-CNN's
    pred_T and the rest from the truth gt_T (both (B, 4, 4))."""
    _check_T(pred_T, "pred_T")
    _check_T(gt_T, "gt_T")
    if source not in POSE_SOURCES:
        raise ValueError(f"pose source must be one of {POSE_SOURCES}, got {source!r}")
    if source == "predicted":
        return pred_T.clone()
    T = gt_T.clone()
    t_gt, t_pred = gt_T[:, :3, 3], pred_T[:, :3, 3]
    if source == "rotation":
        T[:, :3, :3] = pred_T[:, :3, :3]
    elif source.startswith("rotation_"):
        axis = "xyz".index(source[-1])
        error = torch.deg2rad(rotation_errors_deg(pred_T, gt_T))
        only = torch.zeros_like(error)
        only[:, axis] = error[:, axis]
        T[:, :3, :3] = axis_angle_to_rotation_matrix(only) @ gt_T[:, :3, :3]
    elif source == "translation":
        T[:, :3, 3] = t_pred
    elif source == "direction":
        T[:, :3, 3] = t_pred / t_pred.norm(dim=1, keepdim=True).clamp_min(1e-9) * t_gt.norm(dim=1, keepdim=True)
    elif source == "length":
        T[:, :3, 3] = t_gt / t_gt.norm(dim=1, keepdim=True).clamp_min(1e-9) * t_pred.norm(dim=1, keepdim=True)
    return T


def tilt_landscape(target: torch.Tensor, source: torch.Tensor, K: torch.Tensor, s_T_t: torch.Tensor,
                   plane: torch.Tensor, road_mask: torch.Tensor,
                   offsets_deg: Sequence[float] = DEFAULT_OFFSETS_DEG, tilt: str = "pitch") -> torch.Tensor:
    """The road homography loss (len(offsets_deg),) of one frame pair under ego-motion s_T_t for the
    plane `plane` with its tilt (pitch or roll) offset by each of offsets_deg.

    Args:
        target, source: (B, 3, H, W) frames t and s in [0, 1].
        K: (B, 3, 3) intrinsics in pixels of these images.
        s_T_t: (B, 4, 4) T_{t->s}.
        plane: (B, 4) (nx, ny, nz, h) of frame t (METHOD.md: N^T P + h = 0, N up).
        road_mask: (B, 1, H, W) road mask of frame t.
    """
    if plane.dim() != 2 or plane.shape[1] != 4:
        raise ValueError(f"plane must have shape (B, 4) of (nx, ny, nz, h), got {tuple(plane.shape)}")
    losses = []
    for offset in offsets_deg:
        H = plane_homography(K, s_T_t, tilt_normals(plane[:, :3], offset, tilt), plane[:, 3])
        losses.append(homography_loss(target, source, H, road_mask).loss)
    return torch.stack(losses)


# Scales of depth and translation together along the scale/pitch valley, and the weights of E_r scanned.
DEFAULT_VALLEY_SCALES = (0.8, 0.9, 1.0, 1.1, 1.2)
DEFAULT_VALLEY_WEIGHTS = (0.0, 0.01, 0.1)


def valley_landscape(batches: Iterable[Mapping[str, torch.Tensor]], frame_ids: Sequence[int],
                     scales: Sequence[float] = DEFAULT_VALLEY_SCALES, offsets_deg: Sequence[float] = DEFAULT_OFFSETS_DEG,
                     weights: Sequence[float] = DEFAULT_VALLEY_WEIGHTS, max_plane_depth: float = 30.0) -> dict:
    """The scale/pitch valley of the road losses on GT batches, with and without the depth-plane term.

    Depth and translation scaled together by k leave the photometric loss as it is, so k is free for
    it; along the valley the homography loss xi E_h is nearly as low at k != 1 as at 1 once the plane
    tilts. For each k this finds the pitch offset of the GT plane that minimises E_h + w E_r, where E_h
    uses the GT pose with its translation x k and E_r (losses.road_depth) the GT depth x k, and reports
    the minimum and where it lies, for each weight w. Batches need image, K, inv_K, road_mask, depth_gt,
    pose_gt and plane_gt (the synthetic world's validation split).
    """
    e_h = np.zeros((len(scales), len(offsets_deg)))
    e_r = np.zeros_like(e_h)
    samples = 0
    for batch in batches:
        target = batch["image"][:, 0].float()
        K, inv_K, plane = batch["K"].float(), batch["inv_K"].float(), batch["plane_gt"].float()
        depth = batch["depth_gt"].float()
        mask = batch["road_mask"].float()
        samples += target.shape[0]
        for i, k in enumerate(scales):
            for j, offset in enumerate(offsets_deg):
                normal = tilt_normals(plane[:, :3], offset, "pitch")
                e_r[i, j] += float(road_depth_loss(k * depth.clamp(min=1e-3), normal, plane[:, 3], inv_K, mask * (depth > 0),
                                                   max_plane_depth=max_plane_depth).loss) * target.shape[0]
                for f in range(1, len(frame_ids)):
                    T = batch["pose_gt"][:, f].float().clone()
                    T[:, :3, 3] *= k
                    H = plane_homography(K, T, normal, plane[:, 3])
                    loss = homography_loss(target, batch["image"][:, f].float(), H, mask).loss
                    e_h[i, j] += float(loss) * target.shape[0] / (len(frame_ids) - 1)
    if samples == 0:
        raise ValueError("no batches to scan")
    e_h, e_r = e_h / samples, e_r / samples
    out = {"samples": samples, "scales": list(scales), "offsets_deg": list(offsets_deg), "weights": {}}
    for w in weights:
        total = e_h + w * e_r
        best = total.argmin(axis=1)
        rows = [{"scale": k, "best_offset_deg": float(offsets_deg[b]), "min": round(float(total[i, b]), 6)}
                for i, (k, b) in enumerate(zip(scales, best))]
        at_one = min(r["min"] for r, k in zip(rows, scales) if abs(k - 1.0) < 1e-9) if 1.0 in scales else None
        for r in rows:
            r["rise"] = None if not at_one else round(r["min"] / at_one - 1.0, 4)
        out["weights"][str(w)] = rows
    return out


def homography_shift_px(K: torch.Tensor, T_a: torch.Tensor, plane_a: torch.Tensor, T_b: torch.Tensor,
                        plane_b: torch.Tensor, road_mask: torch.Tensor, stride: int = 2) -> np.ndarray:
    """Per sample (B,): the mean distance in pixels between where two (pose, plane) hypotheses send the road
    pixels of frame t (evaluation.homography.dense_homography_error on every `stride`-th pixel); NaN for a
    sample without road. K (B, 3, 3), T_a/T_b (B, 4, 4) T_{t->s}, plane_a/plane_b (B, 4), road_mask (B, 1, H, W)."""
    H_a = plane_homography(K, T_a, plane_a[:, :3], plane_a[:, 3]).double().cpu().numpy()
    H_b = plane_homography(K, T_b, plane_b[:, :3], plane_b[:, 3]).double().cpu().numpy()
    masks = road_mask[:, 0].cpu().numpy() > 0.5
    return np.array([dense_homography_error(H_a[i], H_b[i], masks[i], stride) if masks[i].any() else np.nan
                     for i in range(len(masks))])


# What the homography error budget swaps in, one at a time, into the true pose (mixed_pose's sources).
BUDGET_POSE_PARTS = ("rotation", "translation", "direction", "length")


def homography_error_budget(pred_T: torch.Tensor, gt_T: torch.Tensor, pred_planes: torch.Tensor,
                            gt_planes: torch.Tensor, K: torch.Tensor, masks: Sequence[np.ndarray]) -> dict:
    """Which part of a predicted road homography is wrong: the exact-H grid error (mean and median px over
    the pairs, evaluation.homography.dense_homography_error on each mask's road pixels) of homographies built
    from the truth with one predicted part put in at a time.

    pred_T, gt_T (N, 4, 4) T_{t->s}; pred_planes, gt_planes (N, 4) (n, h) of frame t's road in its camera;
    K (3, 3) of the pixels the masks (N of (H, W) bool) are in. Rows: "ours" (predicted pose and plane),
    "true pose, our plane", "true pose but our <part>" with our plane for each BUDGET_POSE_PARTS, and
    "our pose, true plane".
    """
    _check_T(pred_T, "pred_T")
    _check_T(gt_T, "gt_T")
    n = pred_T.shape[0]
    for name, planes in (("pred_planes", pred_planes), ("gt_planes", gt_planes)):
        if planes.shape != (n, 4):
            raise ValueError(f"{name} must be (N, 4) with N = {n} pairs, got {tuple(planes.shape)}")
    if len(masks) != n:
        raise ValueError(f"masks must hold one road mask a pair ({n}), got {len(masks)}")
    pred_T, gt_T, pred_planes, gt_planes = (x.double() for x in (pred_T, gt_T, pred_planes, gt_planes))
    Ks = torch.as_tensor(K, dtype=torch.float64).expand(n, 3, 3)

    def homographies(T, planes):
        return plane_homography(Ks, T, planes[:, :3], planes[:, 3]).numpy()

    exact = homographies(gt_T, gt_planes)
    rows = {"ours": homographies(pred_T, pred_planes), "true pose, our plane": homographies(gt_T, pred_planes)}
    for part in BUDGET_POSE_PARTS:
        rows[f"true pose but our {part}"] = homographies(mixed_pose(pred_T, gt_T, part), pred_planes)
    rows["our pose, true plane"] = homographies(pred_T, gt_planes)
    out = {}
    for name, Hs in rows.items():
        errors = np.array([dense_homography_error(Hs[i], exact[i], masks[i]) for i in range(n)])
        out[name] = {"mean_px": round(float(errors.mean()), 4), "median_px": round(float(np.median(errors)), 4)}
    lengths = pred_T[:, :3, 3].norm(dim=1).numpy(), gt_T[:, :3, 3].norm(dim=1).numpy()
    rotations = rotation_errors_deg(pred_T, torch.eye(4, dtype=torch.float64).expand_as(pred_T)).numpy()
    true_rotations = rotation_errors_deg(gt_T, torch.eye(4, dtype=torch.float64).expand_as(gt_T)).numpy()
    out["pairs"] = n
    out["rotation_gain"] = _gain([rotations], [true_rotations])
    out["translation_length_m"] = {"pred_mean": round(float(lengths[0].mean()), 4), "gt_mean": round(float(lengths[1].mean()), 4),
                                   "corr": round(float(np.corrcoef(lengths[0], lengths[1])[0, 1]), 4) if n > 1 else None}
    return out


def _stats(rows: list[np.ndarray]) -> dict:
    values = np.concatenate(rows).astype(np.float64)
    return {"mean": values.mean(0).round(4).tolist(), "rms": np.sqrt((values**2).mean(0)).round(4).tolist()}


def _gain(pred: list[np.ndarray], gt: list[np.ndarray]) -> dict:
    """Per axis: the least-squares slope of predicted on true rotation (1: full size, < 1: shrunk towards 0)
    and their correlation; None for an axis the truth does not move about."""
    p, g = np.concatenate(pred).astype(np.float64), np.concatenate(gt).astype(np.float64)
    slope, corr = [], []
    for a in range(p.shape[1]):
        var = g[:, a].var()
        moves = var > 1e-12
        slope.append(round(float(np.cov(p[:, a], g[:, a], bias=True)[0, 1] / var), 4) if moves else None)
        corr.append(round(float(np.corrcoef(p[:, a], g[:, a])[0, 1]), 4) if moves and p[:, a].var() > 1e-12 else None)
    return {"slope": slope, "corr": corr}


def plane_diagnosis(model, batches: Iterable[Mapping[str, torch.Tensor]], frame_ids: Sequence[int],
                    offsets_deg: Sequence[float] = DEFAULT_OFFSETS_DEG,
                    sources: Sequence[str] = POSE_SOURCES, tilt: str = "pitch",
                    road_step_downsample: int = INFERENCE_DOWNSAMPLE) -> dict:
    """Pose errors and homography-loss landscapes of a RoadSfMModule over batches (sample dicts of
    docs/DESIGN.md with pose_gt and plane_gt), per source frame id, over offsets of the plane's `tilt`.

    Returns {"samples", "offsets_deg", "ground" (evaluation.ground.ground_normal_errors of the Ground-CNN on
    these batches, None without one), "frames": {fid: {"rotation_error_deg": {mean, rms} (x, y, z),
    "rotation_gain": {slope, corr} (x, y, z) of the predicted on the true axis-angle rotation,
    "translation_error_m": {mean, rms} (x, y, z) of t_pred - t_gt, "shift_px": mean road-pixel shift of
    the homography from the Pose-CNN's errors ("predicted", "rotation", "translation") and from a +1 deg
    tilt of the true plane ("tilt_1deg"), "landscape": {source: {"loss", "best_offset_deg"}}}}}.

    sources: POSE_SOURCES's mixes of the Pose-CNN's and the true pose, and "road_step": the Pose-CNN's transform
    with its step length from the road (road_step.road_steps on the pair, the model's plane and the target's road
    mask, with the model's E_t grids scored at 1 / road_step_downsample of the batch's resolution, evaluate.py's
    default). That one needs the model's "normal" and "height", and adds to each frame
    "road_step": {"used": the share of pairs whose length came from the road, "translation_error_m": {mean, rms}}.
    """
    for source in sources:
        if source not in PLANE_SOURCES:
            raise ValueError(f"pose source must be one of {PLANE_SOURCES}, got {source!r}")
    with_road_step = "road_step" in sources
    grids = sweep_settings(getattr(model, "loss_settings", None), road_step_downsample) if with_road_step else {}
    if tilt not in TILTS:
        raise ValueError(f"tilt must be one of {TILTS}, got {tilt!r}")
    fids = [int(f) for f in frame_ids[1:]]
    acc = {f: {"rot": [], "rot_pred": [], "rot_gt": [], "trans": [], "road_trans": [], "road_used": [], "loss": {s: 0.0 for s in sources},
               "shift": {k: [] for k in ("predicted", "rotation", "translation", "tilt_1deg")}} for f in fids}
    batches_seen, samples = 0, 0
    normals, gt_normals = [], []
    with torch.no_grad():
        for batch in batches:
            if not (bool(batch["has_pose_gt"].all()) and bool(batch["has_plane_gt"].all())):
                raise ValueError("plane diagnosis needs GT poses and planes for every sample (the synthetic world has them)")
            out = model(batch["image"])
            images, K = batch["image"].float(), batch["K"].float()
            plane, mask = batch["plane_gt"].float(), batch["road_mask"].float()
            if with_road_step and (out.get("normal") is None or out.get("height") is None):
                raise ValueError("the road_step source needs a model with a Ground-CNN (its normal and height)")
            if out.get("normal") is not None:
                normals.append(out["normal"].float().numpy())
                gt_normals.append(plane[:, :3].numpy())
            tilted = torch.cat([tilt_normals(plane[:, :3], 1.0, tilt), plane[:, 3:]], dim=1)
            for j, fid in enumerate(fids):
                gt_T, pred_T = batch["pose_gt"][:, j + 1].float(), out["s_T_t"][:, j].float()
                a = acc[fid]
                a["rot"].append(rotation_errors_deg(pred_T, gt_T).numpy())
                for key, T in (("rot_pred", pred_T), ("rot_gt", gt_T)):
                    a[key].append(np.degrees(rotation_matrix_to_axis_angle(T[:, :3, :3].double()).numpy()))
                a["trans"].append((pred_T[:, :3, 3] - gt_T[:, :3, 3]).numpy())
                for name in ("predicted", "rotation", "translation"):
                    a["shift"][name].append(homography_shift_px(K, mixed_pose(pred_T, gt_T, name), plane, gt_T, plane, mask))
                a["shift"]["tilt_1deg"].append(homography_shift_px(K, gt_T, tilted, gt_T, plane, mask))
                if with_road_step:
                    steps = road_steps(images[:, 0], images[:, j + 1], K, pred_T, out["normal"].float(),
                                       scaled_height(out["height"].float(), model.camera_height, model.loss_settings.scale_mode),
                                       mask, source_before_target=fid < 0, **grids)
                    a["road_trans"].append((steps.s_T_t[:, :3, 3] - gt_T[:, :3, 3]).numpy())
                    a["road_used"].append(steps.used.numpy())
                for source in sources:
                    T = steps.s_T_t if source == "road_step" else mixed_pose(pred_T, gt_T, source)
                    a["loss"][source] += tilt_landscape(images[:, 0], images[:, j + 1], K, T, plane, mask, offsets_deg, tilt).numpy()
            batches_seen += 1
            samples += images.shape[0]
    if batches_seen == 0:
        raise ValueError("plane diagnosis got no batch")
    frames = {}
    for fid, a in acc.items():
        landscape = {}
        for source in sources:
            loss = a["loss"][source] / batches_seen
            landscape[source] = {"loss": loss.round(6).tolist(), "best_offset_deg": float(offsets_deg[int(loss.argmin())])}
        frames[str(fid)] = {
            "rotation_error_deg": _stats(a["rot"]),
            "rotation_gain": _gain(a["rot_pred"], a["rot_gt"]),
            "translation_error_m": _stats(a["trans"]),
            "shift_px": {k: round(float(np.nanmean(np.concatenate(v))), 4) for k, v in a["shift"].items()},
            "landscape": landscape,
        }
        if with_road_step:
            frames[str(fid)]["road_step"] = {"used": round(float(np.concatenate(a["road_used"]).mean()), 4),
                                             "translation_error_m": _stats(a["road_trans"])}
    ground = ground_normal_errors(np.concatenate(normals), np.concatenate(gt_normals)) if normals else None
    return {"samples": samples, "tilt": tilt, "offsets_deg": list(offsets_deg), "ground": ground, "frames": frames}


# Yaw offsets (degrees a frame) of the ego-motion scanned by `diagnose yaw`: the Pose-CNN's biases on straight
# held-out pairs have been -0.01..-0.08 deg a pair, its turns' errors up to 0.2 deg (BENCHMARKS.md, issue 9 D).
DEFAULT_YAW_OFFSETS_DEG = tuple(np.round(np.arange(-0.3, 0.301, 0.05), 2).tolist())
# How the pairs are grouped by the true yaw of the motion (deg a frame): straight below the first, a turn beyond
# the second (BENCHMARKS' yaw splits).
STRAIGHT_YAW_DEG, TURN_YAW_DEG = 0.25, 0.5
# Where the synthetic world has no surface (sky, depth 0), the true-depth landscape puts it this far (m).
SKY_DEPTH_M = 1000.0
YAW_CONDITIONS = ("predicted", "true pose", "true pose and depth")


def motion_yaw_deg(s_T_t: torch.Tensor, frame_id: int) -> torch.Tensor:
    """The ego-motion's yaw (B,) in degrees a frame, positive turning right (odometry.relative_yaw_deg), from
    T_{t->s} (B, 4, 4) of the source at frame_id (frame s = t + frame_id, frame_id != 0)."""
    _check_T(s_T_t, "s_T_t")
    if frame_id == 0:
        raise ValueError("frame_id 0 is the target itself: no motion")
    yaw = relative_yaw_deg(s_T_t[:, :3, :3].detach().double().cpu().numpy())  # R = R_s^T R_t: the turn from s to t
    return torch.from_numpy(-yaw / frame_id).to(device=s_T_t.device, dtype=s_T_t.dtype)


def yawed_pose(s_T_t: torch.Tensor, frame_id: int, offset_deg: float) -> torch.Tensor:
    """T_{t->s} (B, 4, 4) with camera s turned about its own y axis, where it stands, so that the ego-motion's
    yaw (motion_yaw_deg) grows by offset_deg a frame."""
    _check_T(s_T_t, "s_T_t")
    turn = torch.zeros(s_T_t.shape[0], 3, dtype=s_T_t.dtype, device=s_T_t.device)
    turn[:, 1] = -frame_id * math.radians(offset_deg)  # about y: yaw in the sense of odometry.relative_yaw_deg
    return pose_vec_to_transform(turn, torch.zeros_like(turn)) @ s_T_t


def yaw_diagnosis(model, batches: Iterable[Mapping[str, torch.Tensor]], frame_ids: Sequence[int],
                  offsets_deg: Sequence[float] = DEFAULT_YAW_OFFSETS_DEG) -> dict:
    """Where the photometric loss E_p wants the ego-motion's yaw, against where the Pose-CNN puts it.

    For each group of pairs by true yaw (straight, right turn, left turn: STRAIGHT_YAW_DEG, TURN_YAW_DEG, on
    every source's motion), E_p (`model.photometric_loss`, the training loss) over yaw offsets a frame added
    to every source's ego-motion (yawed_pose), under three conditions: the Pose-CNN's pose and depth
    ("predicted"), the true pose with the Depth-CNN's depth ("true pose"), and the true pose and depth
    ("true pose and depth"; sky at SKY_DEPTH_M; left out unless every sample has GT depth, which the training
    split does not load). A loss that is right is lowest at offset 0 under the third;
    under the first, the lowest point is where training pulls the Pose-CNN from where it stands.

    model: a RoadSfMModule (or anything with its `__call__` outputs "depth" and "s_T_t" and its
    `photometric_loss` and `photometric_identity`); batches: sample dicts (docs/DESIGN.md) with pose_gt (and depth_gt).
    Returns {"samples", "offsets_deg", "groups": {group: {"pairs", "true_yaw_deg", "pose_cnn_yaw_error_deg"
    (mean over sources of predicted minus true motion yaw), "landscape": {condition: {"loss",
    "best_offset_deg" (grid), "min_offset_deg" (parabola through the lowest three)}}}}}, the offsets sorted.
    """
    offsets_deg = sorted(float(o) for o in offsets_deg)
    fids = [int(f) for f in frame_ids[1:]]
    groups = ("straight", "right turn", "left turn")
    acc = {g: {"n": 0, "true": 0.0, "error": 0.0, "loss": {c: np.zeros(len(offsets_deg)) for c in YAW_CONDITIONS}}
           for g in groups}
    samples, with_depth = 0, True
    with torch.no_grad():
        for batch in batches:
            with_depth = with_depth and bool(batch["has_depth_gt"].all())
            if not bool(batch["has_pose_gt"].all()):
                raise ValueError("yaw diagnosis needs GT poses for every sample (the synthetic world has them)")
            out = model(batch["image"])
            images, K, inv_K = batch["image"].float(), batch["K"].float(), batch["inv_K"].float()
            gt_T, pred_T = batch["pose_gt"][:, 1:].float(), out["s_T_t"].float()
            true_yaw = torch.stack([motion_yaw_deg(gt_T[:, j], f) for j, f in enumerate(fids)], dim=1)
            pred_yaw = torch.stack([motion_yaw_deg(pred_T[:, j], f) for j, f in enumerate(fids)], dim=1)
            conditions = {"predicted": (out["depth"], pred_T), "true pose": (out["depth"], gt_T)}
            if with_depth:
                gt_depth = batch["depth_gt"].float()
                conditions["true pose and depth"] = ([torch.where(gt_depth > 0, gt_depth, torch.full_like(gt_depth, SKY_DEPTH_M))], gt_T)
            members = {"straight": true_yaw.abs().amax(1) < STRAIGHT_YAW_DEG,
                       "right turn": true_yaw.amin(1) > TURN_YAW_DEG, "left turn": true_yaw.amax(1) < -TURN_YAW_DEG}
            for group, member in members.items():
                n = int(member.sum())
                if n == 0:
                    continue
                a = acc[group]
                a["n"] += n
                a["true"] += float(true_yaw[member].mean(1).sum())
                a["error"] += float((pred_yaw - true_yaw)[member].mean(1).sum())
                target, sources = images[member, 0], images[member, 1:]
                identity = model.photometric_identity(target, sources)  # the same for every offset and condition
                for condition, (depths, T) in conditions.items():
                    depths = [d[member].float() for d in depths]
                    for k, offset in enumerate(offsets_deg):
                        shifted = torch.stack([yawed_pose(T[member, j], f, offset) for j, f in enumerate(fids)], dim=1)
                        loss = model.photometric_loss(target, sources, K[member], inv_K[member],
                                                      {"depth": depths, "s_T_t": shifted}, identity=identity)
                        a["loss"][condition][k] += float(loss) * n
            samples += images.shape[0]
    if samples == 0:
        raise ValueError("yaw diagnosis got no batch")
    result = {"samples": samples, "offsets_deg": list(offsets_deg), "groups": {}}
    for group, a in acc.items():
        if a["n"] == 0:
            result["groups"][group] = {"pairs": 0}
            continue
        landscape = {}
        for condition, total in a["loss"].items():
            if condition == "true pose and depth" and not with_depth:
                continue
            loss = total / a["n"]
            lowest = parabola_minimum(torch.from_numpy(loss)[None], torch.tensor(offsets_deg, dtype=torch.float64))
            landscape[condition] = {"loss": loss.round(6).tolist(), "best_offset_deg": float(offsets_deg[int(loss.argmin())]),
                                    "min_offset_deg": round(float(lowest), 4)}
        result["groups"][group] = {"pairs": a["n"], "true_yaw_deg": round(a["true"] / a["n"], 4),
                                   "pose_cnn_yaw_error_deg": round(a["error"] / a["n"], 4), "landscape": landscape}
    return result


def _pose_array(world_T_cam: np.ndarray) -> np.ndarray:
    """world_T_cam as float64 (N, 4, 4) or (N, 3, 4) camera-to-world poses; ValueError for any other shape."""
    T = np.asarray(world_T_cam, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] not in ((4, 4), (3, 4)):
        raise ValueError(f"world_T_cam must have shape (N, 4, 4) or (N, 3, 4), got {T.shape}")
    return T


def road_ahead_pitch_deg(world_T_cam: np.ndarray, ahead_m: tuple[float, float] = ROAD_AHEAD_M) -> np.ndarray:
    """Pitch (N,) in degrees of the road ahead in each camera frame, in the sense of
    evaluation.ground.normal_tilts_deg (positive: the plane's normal leans towards the optical axis).

    The camera keeps its height over the road, so the path it drives between ahead_m[0] and ahead_m[1]
    metres on runs parallel to the road there: with d that path's direction in camera i (a least-squares
    line through the origin in the y-z plane, camera y down), N^T d = 0 gives tan(pitch) = d_y / d_z.
    NaN where fewer than 3 later frames lie in that stretch (the end of a drive).

    world_T_cam: (N, 4, 4) camera-to-world poses (KITTI pose files: camera i in the frame of camera 0).
    """
    T = _pose_array(world_T_cam)
    near, far = ahead_m
    if not 0 <= near < far:
        raise ValueError(f"ahead_m must be (near, far) with 0 <= near < far metres, got {ahead_m}")
    centres, R = T[:, :3, 3], T[:, :3, :3]
    arc = trajectory_distances(T)  # non-decreasing: each stretch ahead is one slice
    first = np.maximum(np.searchsorted(arc, arc + near, side="left"), np.arange(len(T)) + 1)
    last = np.searchsorted(arc, arc + far, side="right")
    out = np.full(len(T), np.nan)
    for i in range(len(T)):
        if last[i] - first[i] < 3:
            continue
        p = (centres[first[i]:last[i]] - centres[i]) @ R[i]  # R_i^T (c_j - c_i): the later centres in camera i
        slope = float((p[:, 1] * p[:, 2]).sum() / (p[:, 2] ** 2).sum())
        out[i] = math.degrees(math.atan(slope))
    return out


YAW_THRESHOLDS_DEG = (0.1, 0.5, 1.0)


def frame_yaw_deg(world_T_cam: np.ndarray, min_step_m: float = MOVING_STEP_M) -> np.ndarray:
    """Yaw (M,) in degrees between consecutive frames that move more than min_step_m: the rotation of camera
    i + 1 against camera i about camera i's y axis (positive turning right, camera y down).

    world_T_cam: (N, 4, 4) or (N, 3, 4) camera-to-world poses (a KITTI pose file)."""
    T = _pose_array(world_T_cam)
    R = T[:, :3, :3]
    yaw = relative_yaw_deg(np.einsum("nji,njk->nik", R[:-1], R[1:]))  # R_i^T R_{i+1}
    return yaw[np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1) > min_step_m]


def yaw_statistics(yaws: np.ndarray, thresholds_deg: Sequence[float] = YAW_THRESHOLDS_DEG) -> dict:
    """How much a set of drives turns: per-frame yaw sd and the share of moving pairs turning by more than
    each threshold (KITTI odometry GT 00-10: sd 1.0 deg; 60 / 27 / 18 % beyond 0.1 / 0.5 / 1 deg)."""
    y = np.asarray(yaws, dtype=np.float64)
    if len(y) == 0:
        return {"pairs": 0}
    out = {"pairs": int(len(y)), "std_deg": round(float(y.std()), 3)}
    for t in thresholds_deg:
        out[f"share_above_{t:g}_deg"] = round(float((np.abs(y) > t).mean()), 3)
    return out


def plane_statistics(normals: Sequence[np.ndarray], prior: Sequence[float] = (0.0, -1.0, 0.0)) -> dict:
    """How far GT road normals (one (N_i, 3) array a sequence) lie from a fixed prior normal, and how
    they tilt (evaluation.ground.normal_tilts_deg): the prior's mean angle error over all frames, mean
    pitch and roll over all frames, and the per-sequence pitch and roll sd (median, min, max)."""
    if not normals or any(np.ndim(n) != 2 or np.shape(n)[1] != 3 or len(n) == 0 for n in normals):
        raise ValueError("normals must be a non-empty list of (N, 3) arrays, one a sequence")
    prior = np.asarray(prior, dtype=np.float64)
    tilts = [normal_tilts_deg(np.asarray(n, dtype=np.float64)) for n in normals]
    pitch = np.concatenate([p for p, _ in tilts])
    roll = np.concatenate([r for _, r in tilts])
    errors = np.concatenate([normal_angle_deg(np.broadcast_to(prior, np.shape(n)), np.asarray(n)) for n in normals])

    def per_sequence(values):
        return {"median_deg": round(float(np.median(values)), 3), "min_deg": round(float(np.min(values)), 3),
                "max_deg": round(float(np.max(values)), 3)}

    return {
        "sequences": len(normals), "frames": int(len(pitch)),
        "prior_mean_error_deg": round(float(errors.mean()), 3),
        "pitch_mean_deg": round(float(pitch.mean()), 3), "roll_mean_deg": round(float(roll.mean()), 3),
        "pitch_sd_per_sequence": per_sequence([p.std() for p, _ in tilts]),
        "roll_sd_per_sequence": per_sequence([r.std() for _, r in tilts]),
    }


def world_normals(world_dir: Path | None = None, preset_name: str | None = None, seed: int | None = None) -> list[np.ndarray]:
    """GT road normals of each sequence: read from a written world's planes_2.txt files, or drawn from a
    preset's trajectories (with another seed) without rendering a frame."""
    if world_dir is not None:
        files = sorted(Path(world_dir).glob("odometry/sequences/*/planes_2.txt"))
        if not files:
            raise FileNotFoundError(f"no odometry/sequences/*/planes_2.txt under {world_dir}: not a synthetic world")
        out = []
        for f in files:
            table = np.loadtxt(f, ndmin=2)
            if table.shape[1] != 4:
                raise ValueError(f"{f}: expected 4 numbers a line (nx ny nz h), got {table.shape[1]}")
            out.append(table[:, :3])
        return out
    from ..data.synthetic.config import preset
    from ..data.synthetic.world import SequenceWorld

    cfg = preset(preset_name or "default")
    cfg = cfg.replace(width=16, height=16, **({} if seed is None else {"seed": seed}))  # size does not change a drive
    return [SequenceWorld(cfg, i, n).trajectory.normal for i, n in enumerate(cfg.all_frames)]


def _spread(values: np.ndarray) -> dict:
    v = values[np.isfinite(values)]
    if len(v) == 0:
        return {"frames": 0}
    p5, p95 = np.percentile(v, [5, 95])
    return {"frames": int(len(v)), "mean_deg": round(float(v.mean()), 3), "std_deg": round(float(v.std()), 3),
            "p5_deg": round(float(p5), 3), "p95_deg": round(float(p95), 3)}


def _num(x) -> str:
    return "-" if x is None else f"{x:.3f}"


def _vec(values) -> str:
    return "(" + ", ".join(_num(v) for v in values) + ")"


def _format_plane(result: dict) -> str:
    offsets = result["offsets_deg"]
    lines = [f"{result['samples']} samples"]
    ground = result.get("ground")
    if ground:
        pitch, roll = ground["pitch"], ground["roll"]
        lines.append(f"Ground-CNN: normal error {ground['mean_deg']:.3f} deg ({ground['offset_removed_mean_deg']:.3f} without "
                     f"its constant offset); pitch bias {pitch['bias_deg']:+.3f}, error sd {pitch['error_std_deg']:.3f}, "
                     f"corr {_num(pitch['corr'])}; roll bias {roll['bias_deg']:+.3f}, corr {_num(roll['corr'])}")
    lines.append(f"homography loss over the {result['tilt']} offset of the true plane (deg): " + " ".join(f"{o:+g}" for o in offsets))
    for fid, r in result["frames"].items():
        rot, tr, shift = r["rotation_error_deg"], r["translation_error_m"], r["shift_px"]
        lines += [
            f"source frame {fid}:",
            f"  rotation error deg (x pitch, y yaw, z roll): mean {_vec(rot['mean'])}  rms {_vec(rot['rms'])}",
            f"  rotation gain (slope of predicted on true; x, y, z): {_vec(r['rotation_gain']['slope'])}  "
            f"corr {_vec(r['rotation_gain']['corr'])}",
            f"  translation error m (x, y, z): mean {_vec(tr['mean'])}  rms {_vec(tr['rms'])}",
            f"  road-pixel shift px: Pose-CNN {shift['predicted']}, its rotation {shift['rotation']}, "
            f"its translation {shift['translation']}; +1 deg of plane {result['tilt']} {shift['tilt_1deg']}",
        ]
        if "road_step" in r:
            rs = r["road_step"]
            lines.append(f"  road-step translation error m (x, y, z): mean {_vec(rs['translation_error_m']['mean'])}  "
                         f"rms {_vec(rs['translation_error_m']['rms'])}; length from the road on {100 * rs['used']:.0f} % of pairs")
        for source, s in r["landscape"].items():
            lines.append(f"  {source:<11} best {s['best_offset_deg']:+.2f}  " + " ".join(f"{x:.5f}" for x in s["loss"]))
    return "\n".join(lines)


def _format_yaw(result: dict) -> str:
    lines = [f"{result['samples']} samples; E_p over a yaw offset of every source's ego-motion (deg a frame, "
             "positive: more to the right): " + " ".join(f"{o:+g}" for o in result["offsets_deg"])]
    for group, r in result["groups"].items():
        if not r["pairs"]:
            lines.append(f"{group}: no pairs")
            continue
        lines.append(f"{group}: {r['pairs']} pairs, true yaw {r['true_yaw_deg']:+.3f} deg a frame, "
                     f"Pose-CNN's yaw error {r['pose_cnn_yaw_error_deg']:+.4f}")
        for condition, s in r["landscape"].items():
            lines.append(f"  {condition:<19} lowest at {s['min_offset_deg']:+.3f} (grid {s['best_offset_deg']:+.2f})  "
                         + " ".join(f"{x:.5f}" for x in s["loss"]))
    return "\n".join(lines)


def _format_valley(result: dict) -> str:
    lines = [f"{result['samples']} samples; for each scale k of depth and translation: min over the plane's pitch "
             "offset of E_h + w E_r, where it lies, and its rise over k = 1"]
    for weight, rows in result["weights"].items():
        cells = []
        for r in rows:
            rise = "-" if r["rise"] is None else f"{100 * r['rise']:+.1f} %"
            cells.append(f"k {r['scale']:.2f}: {r['min']:.5f} at {r['best_offset_deg']:+.2f} deg ({rise})")
        lines.append(f"w = {weight}: " + "; ".join(cells))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """`python -m roadsfm.evaluation.diagnose plane CKPT [--batches N] [overrides]`,
    `python -m roadsfm.evaluation.diagnose yaw CKPT [--batches N] [overrides]`,
    `python -m roadsfm.evaluation.diagnose trajectory POSES.txt [...]` or
    `python -m roadsfm.evaluation.diagnose world [WORLD_DIR | --preset P --seed S]` or
    `python -m roadsfm.evaluation.diagnose homography CKPT [evaluate.py overrides]` or
    `python -m roadsfm.evaluation.diagnose readout CKPT --fit WORLD --test WORLD [WORLD ...]`."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m roadsfm.evaluation.diagnose", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("plane", help="pose errors and homography-loss landscapes of a checkpoint")
    p.add_argument("ckpt", help="a checkpoint written by train.py")
    p.add_argument("overrides", nargs="*", help="train-config overrides for the data, e.g. experiment=quickstart")
    p.add_argument("--batches", type=int, default=4, help="validation batches to use (default 4)")
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--split", choices=["val", "train"], default="val",
                   help="batches of the validation or the training split (add data.flip_augment=false for unflipped ones)")
    p.add_argument("--tilt", choices=TILTS, default="pitch", help="which tilt of the plane to scan (default pitch)")
    p.add_argument("--offsets", type=float, nargs="+", default=list(DEFAULT_OFFSETS_DEG), help="tilt offsets, degrees")
    p.add_argument("--sources", nargs="+", default=list(POSE_SOURCES), choices=PLANE_SOURCES,
                   help="poses to scan under (default: every mix of POSE_SOURCES; road_step: the road-step pose, "
                        "which needs a Ground-CNN)")
    p.add_argument("--road-step-downsample", type=int, default=INFERENCE_DOWNSAMPLE,
                   help="the road_step source's sweep scored at 1/N of the batch's resolution "
                        f"(default {INFERENCE_DOWNSAMPLE}, evaluate.py's road_step_downsample)")
    p.add_argument("--out", type=Path, help="also write the result as JSON here")
    t = sub.add_parser("trajectory", help="pitch of the road ahead and per-frame yaw along KITTI-format pose files")
    t.add_argument("poses", nargs="+", type=Path, help="KITTI pose files (12 numbers a line)")
    t.add_argument("--ahead", type=float, nargs=2, default=list(ROAD_AHEAD_M), metavar=("NEAR", "FAR"))
    t.add_argument("--out", type=Path, help="also write the result as JSON here")
    v = sub.add_parser("valley", help="the scale/pitch valley of E_h + w E_r on GT batches (no checkpoint)")
    v.add_argument("overrides", nargs="*", help="train-config overrides for the data, e.g. experiment=quickstart")
    v.add_argument("--batches", type=int, default=4)
    v.add_argument("--batch-size", type=int, default=8)
    v.add_argument("--scales", type=float, nargs="+", default=list(DEFAULT_VALLEY_SCALES))
    v.add_argument("--offsets", type=float, nargs="+", default=list(DEFAULT_OFFSETS_DEG), help="pitch offsets, degrees")
    v.add_argument("--weights", type=float, nargs="+", default=list(DEFAULT_VALLEY_WEIGHTS), help="weights w of E_r")
    v.add_argument("--out", type=Path, help="also write the result as JSON here")
    h = sub.add_parser("homography", help="which part of a checkpoint's road homography is wrong, on a synthetic test sequence")
    h.add_argument("ckpt", help="a checkpoint written by train.py")
    h.add_argument("overrides", nargs="*", help="evaluate.py overrides for the data, e.g. data.root=data/heldout/seed3917")
    h.add_argument("--out", type=Path, help="also write the result as JSON here")
    r = sub.add_parser("readout", help="how well the Ground-CNN's pooled features carry the true pitch and roll on new roads")
    r.add_argument("ckpt", help="a checkpoint written by train.py")
    r.add_argument("--fit", required=True, type=Path, help="a synthetic world (data.root) whose test sequences the readout is fitted on")
    r.add_argument("--test", required=True, nargs="+", type=Path, help="the worlds it is tested on (new roads)")
    r.add_argument("--grids", nargs="+", default=[f"{a}x{b}" for a, b in readout.DEFAULT_GRIDS],
                   help="pooling grids ROWSxCOLS to read the features through (default 1x1 1x4)")
    r.add_argument("--ridge", type=float, nargs="+", default=list(readout.DEFAULT_RIDGE),
                   help="ridge weights tried, times the fit frames (chosen by leave-one-out error on the fit world)")
    r.add_argument("--max-frames", type=int, default=None, help="cap on the frames of each sequence")
    r.add_argument("--batch-size", type=int, default=8)
    r.add_argument("--out", type=Path, help="also write the result as JSON here")
    y = sub.add_parser("yaw", help="where the photometric loss wants the ego-motion's yaw, against the Pose-CNN's")
    y.add_argument("ckpt", help="a checkpoint written by train.py")
    y.add_argument("overrides", nargs="*", help="train-config overrides for the data, e.g. data.root=data/heldout/seed3917")
    y.add_argument("--batches", type=int, default=4, help="batches to use (default 4)")
    y.add_argument("--batch-size", type=int, default=16)
    y.add_argument("--split", choices=["val", "train"], default="val", help="which split's batches (default val)")
    y.add_argument("--offsets", type=float, nargs="+", default=list(DEFAULT_YAW_OFFSETS_DEG), help="yaw offsets, degrees a frame")
    y.add_argument("--out", type=Path, help="also write the result as JSON here")
    w = sub.add_parser("world", help="the GT road planes of a synthetic world against the calibrated prior")
    w.add_argument("world_dir", nargs="?", type=Path, help="a written world (reads its planes_2.txt files)")
    w.add_argument("--preset", default=None, help="instead: a preset's trajectories, not rendered (default: default)")
    w.add_argument("--seed", type=int, default=None, help="with --preset: another seed (new roads, same car)")
    w.add_argument("--out", type=Path, help="also write the result as JSON here")
    args = parser.parse_args(argv)
    if args.command == "world":
        if args.world_dir is not None and (args.preset or args.seed is not None):
            parser.error("give a world folder or --preset/--seed, not both")
        try:
            result = plane_statistics(world_normals(args.world_dir, args.preset, args.seed))
        except (OSError, ValueError) as err:
            parser.error(str(err))
        print(json.dumps(result, indent=2))
    elif args.command == "valley":
        if args.batches < 1:
            parser.error(f"--batches must be at least 1, got {args.batches}")
        import itertools

        datamodule = _datamodule(args.overrides, args.batch_size, "validate")
        batches = itertools.islice(iter(datamodule.val_dataloader()), args.batches)
        result = valley_landscape(batches, datamodule.frame_ids, args.scales, args.offsets, args.weights)
        print(_format_valley(result))
    elif args.command == "homography":
        result = _run_homography(args, parser)
        print(_format_budget(result))
    elif args.command == "readout":
        result = _run_readout(args, parser)
        print(readout.format_readout(result))
    elif args.command in ("plane", "yaw"):
        if args.batches < 1:
            parser.error(f"--batches must be at least 1, got {args.batches}")
        if args.command == "plane" and args.road_step_downsample < 1:
            parser.error(f"--road-step-downsample must be at least 1 (1: the batch's resolution), got {args.road_step_downsample}")
        model, batches = _checkpoint_batches(args, parser)
        if args.command == "plane":
            result = plane_diagnosis(model, batches, model.frame_ids, args.offsets, args.sources, args.tilt,
                                     road_step_downsample=args.road_step_downsample)
            print(_format_plane(result))
        else:
            result = yaw_diagnosis(model, batches, model.frame_ids, args.offsets)
            print(_format_yaw(result))
    else:
        result, yaws = {}, []
        for path in args.poses:
            if not path.is_file():
                parser.error(f"poses file {path} does not exist")
            try:
                poses, _, _ = read_pose_file(path)
            except ValueError as err:  # PoseFileError: names the file and line
                parser.error(str(err))
            pitch = _spread(road_ahead_pitch_deg(poses, tuple(args.ahead)))
            yaws.append(frame_yaw_deg(poses))
            result[str(path)] = {**pitch, "yaw": yaw_statistics(yaws[-1])}
            print(f"{path}: road-ahead pitch {pitch}; yaw {result[str(path)]['yaw']}")
        if len(yaws) > 1:
            result["all"] = {"yaw": yaw_statistics(np.concatenate(yaws))}
            print(f"all {len(yaws)} files: yaw {result['all']['yaw']}")
    if args.out is not None:
        atomic_write_text(args.out, json.dumps(result, indent=2))
    return 0


def _datamodule(overrides: Sequence[str], batch_size: int, stage: str):
    """The training config's DataModule (set up for `stage`) under `overrides`, as @hydra.main would build it."""
    import os

    import hydra
    from hydra import compose, initialize_config_dir
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import open_dict

    from ..config import CONFIG_DIR, register_resolvers

    register_resolvers()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("train", overrides=[*overrides, f"data.batch_size={batch_size}"], return_hydra_config=True)
    with open_dict(cfg):  # what @hydra.main would set: paths resolve against the working directory
        cfg.hydra.runtime.cwd = os.getcwd()
        cfg.hydra.runtime.output_dir = os.getcwd()
    HydraConfig.instance().set_config(cfg)
    datamodule = hydra.utils.instantiate(cfg.data)
    datamodule.setup(stage)
    return datamodule


def _checkpoint_batches(args, parser):
    """(model, batches): a checkpoint's model and args.batches batches of args.split from the training config's
    data at the checkpoint's resolution and frames (`plane` and `yaw`)."""
    import itertools

    from ..inference import load_model, log_contradictions

    if not Path(args.ckpt).is_file():
        parser.error(f"checkpoint {args.ckpt} does not exist")
    model, spec = load_model(args.ckpt)
    # the checkpoint's resolution and frames first: the user's overrides come after and win (logged)
    from_checkpoint = [f"data.frame_ids=[{','.join(str(f) for f in spec.frame_ids)}]"]
    from_checkpoint += [f"data.{k}={getattr(spec, k)}" for k in ("height", "width") if getattr(spec, k) is not None]
    given = {o.split("=", 1)[0].removeprefix("data."): o.split("=", 1)[1] for o in args.overrides
             if o.split("=", 1)[0] in ("data.height", "data.width")}
    log_contradictions(spec, {k: int(v) for k, v in given.items()}, "the diagnose command line")
    datamodule = _datamodule([*from_checkpoint, *args.overrides], args.batch_size, "fit")
    if list(datamodule.frame_ids) != list(model.frame_ids):
        parser.error(f"data frame_ids {list(datamodule.frame_ids)} differ from the checkpoint's {list(model.frame_ids)}")
    loader = datamodule.val_dataloader() if args.split == "val" else datamodule.train_dataloader()
    return model, itertools.islice(iter(loader), args.batches)


def _run_homography(args, parser) -> dict:
    """homography_error_budget over each test sequence of evaluate.py's data, on the pairs evaluate.py scores
    against the exact H (runner.dense_homography_targets)."""
    import hydra

    from . import runner

    if not Path(args.ckpt).is_file():
        parser.error(f"checkpoint {args.ckpt} does not exist")
    cfg = _compose_eval([f"ckpt_path={args.ckpt}", *args.overrides])
    predictor = runner.load_predictor(cfg, args.ckpt, runner.override_keys(args.overrides))
    data = runner.EvaluationData(hydra.utils.instantiate(cfg.data), cfg)
    result = {}
    for seq in data.sequences:
        gt_poses, gt_planes = data.gt_poses(seq), data.gt_planes(seq)
        if gt_poses is None or gt_planes is None:
            parser.error(f"sequence {seq} has no GT poses and planes: the budget needs the exact H (a synthetic world)")
        frames = data.frames(seq)
        pred = runner.predict_sequence(predictor, data.layout, seq, frames[1:], int(cfg.batch_size), progress=False)
        if pred.normals is None:
            parser.error(f"{args.ckpt} has no Ground-CNN: there is no predicted plane to build a homography from")
        index = {f: i for i, f in enumerate(frames[1:])}
        masks = runner.dense_homography_targets(data, seq, frames)
        targets = list(masks)
        rows = [index[t] for t in targets]
        gt_T = relative_transform(gt_poses[targets], gt_poses[[t - 1 for t in targets]])
        pred_planes = np.concatenate([pred.normals[rows], pred.heights[rows, None]], axis=1)
        result[seq] = homography_error_budget(
            torch.from_numpy(pred.rel_poses[rows]), torch.from_numpy(gt_T), torch.from_numpy(pred_planes),
            torch.from_numpy(np.asarray(gt_planes[targets], dtype=np.float64)), torch.from_numpy(data.native_K(seq)),
            list(masks.values()))
    return result


def _run_readout(args, parser) -> dict:
    """readout.tilt_readout of a checkpoint's Ground-CNN: fitted on the test sequences of args.fit, tested on
    those of each of args.test, at the checkpoint's resolution."""
    from torch.utils.data import DataLoader

    from ..inference import load_model
    from . import runner

    if not Path(args.ckpt).is_file():
        parser.error(f"checkpoint {args.ckpt} does not exist")
    try:
        grids = [readout.parse_grid(g) for g in args.grids]
    except ValueError as err:
        parser.error(f"--grids: {err}")
    if args.max_frames is not None and args.max_frames < 3:
        parser.error(f"--max-frames must be at least 3, got {args.max_frames}")
    for root in [args.fit, *args.test]:
        if not root.is_dir():
            parser.error(f"world {root} does not exist (a folder written by python -m roadsfm.data.synthetic)")
    model, spec = load_model(args.ckpt)
    if model.ground_net is None:
        parser.error(f"{args.ckpt} has no Ground-CNN to read out")
    if spec.size is None:
        parser.error(f"{args.ckpt} does not record its working resolution")

    def world_set(root: Path):
        data = _evaluation_data(root, spec, args.max_frames)
        features, tilts = [], []
        for seq in data.sequences:
            planes = data.gt_planes(seq)
            if planes is None:
                parser.error(f"{root}: sequence {seq} has no GT planes (the readout needs a synthetic world)")
            targets = data.frames(seq)[1:]
            loader = DataLoader(runner.sequence_dataset(data.layout, seq, targets, spec.size),
                                batch_size=args.batch_size, shuffle=False, num_workers=0)
            try:
                features.append(readout.pooled_features(model.ground_net, (b["image"][:, 0] for b in loader), grids))
            except ValueError as err:  # a grid finer than the feature map at the checkpoint's resolution
                parser.error(f"--grids: {err}")
            tilts.append(readout.tilt_targets(np.asarray(planes, dtype=np.float64)[targets, :3]))
        return {g: np.concatenate([f[g] for f in features]) for g in grids}, np.concatenate(tilts)

    fit = world_set(args.fit)
    tests = {str(root): world_set(root) for root in args.test}
    try:
        return readout.tilt_readout(fit, tests, args.ridge)
    except ValueError as err:
        parser.error(str(err))


def _evaluation_data(root: Path, spec, max_frames: int | None):
    """evaluate.py's data (runner.EvaluationData) of the world at root, read at the checkpoint's resolution."""
    import hydra

    from . import runner

    overrides = [f"data.root={root}", f"data.height={spec.height}", f"data.width={spec.width}", "data.num_workers=0"]
    if max_frames is not None:
        overrides.append(f"max_frames={max_frames}")
    cfg = _compose_eval(overrides)
    return runner.EvaluationData(hydra.utils.instantiate(cfg.data), cfg)


def _compose_eval(overrides: Sequence[str]):
    """evaluate.py's config (conf/eval.yaml) under `overrides`."""
    from hydra import compose, initialize_config_dir

    from ..config import CONFIG_DIR, register_resolvers

    register_resolvers()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose("eval", overrides=list(overrides))


def _format_budget(result: dict) -> str:
    lines = []
    for seq, r in result.items():
        lines.append(f"sequence {seq}: road homography error against the exact H, {r['pairs']} pairs (mean / median px)")
        for name, v in r.items():
            if isinstance(v, dict) and "mean_px" in v:
                lines.append(f"  {name:32s} {v['mean_px']:8.3f} / {v['median_px']:.3f}")
        lines.append(f"  rotation gain x / y / z: {r['rotation_gain']['slope']}; translation length m, "
                     f"predicted / true: {r['translation_length_m']['pred_mean']} / {r['translation_length_m']['gt_mean']} "
                     f"(correlation {r['translation_length_m']['corr']})")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
