"""The one depth scorer: the standard error measures under the Eigen-split protocol (Monodepth2's: prediction
resized to the GT size as disparity, Garg crop, 1e-3..80 m, clamping, per-image `median` ratio or the metric
`height` scale), averaged over images. Training validation (`val/depth/*`), evaluate.py and every other
depth figure of the project go through `eigen_image_errors`."""

from __future__ import annotations

from typing import Iterable

import numpy as np
import torch
import torch.nn.functional as F

# Garg et al. (ECCV 2016) crop as fractions of the GT image (top, bottom, left, right), Monodepth2's values.
GARG_CROP = (0.40810811, 0.99189189, 0.03594771, 0.96405229)
# Eigen protocol depth range in metres (Monodepth2's MIN_DEPTH, MAX_DEPTH).
MIN_DEPTH_M = 1e-3
MAX_DEPTH_M = 80.0
DEPTH_METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
# delta thresholds of a1, a2, a3: 1.25, 1.25^2, 1.25^3 (Eigen et al. 2014)
DELTA_BASE = 1.25
SCALE_MODES = ("median", "height", "none")


def _errors_torch(gt: torch.Tensor, pred: torch.Tensor) -> dict[str, torch.Tensor]:
    thresh = torch.maximum(gt / pred, pred / gt)
    diff = gt - pred
    return {
        "abs_rel": torch.mean(torch.abs(diff) / gt),
        "sq_rel": torch.mean(diff**2 / gt),
        "rmse": torch.sqrt(torch.mean(diff**2)),
        "rmse_log": torch.sqrt(torch.mean((torch.log(gt) - torch.log(pred)) ** 2)),
        "a1": torch.mean((thresh < DELTA_BASE).to(gt.dtype)),
        "a2": torch.mean((thresh < DELTA_BASE**2).to(gt.dtype)),
        "a3": torch.mean((thresh < DELTA_BASE**3).to(gt.dtype)),
    }


def compute_depth_errors(gt, pred) -> dict[str, float]:
    """Standard depth errors of one image's valid pixels.

    Args:
        gt, pred: 1-D numpy arrays or torch tensors (P,) of positive depths in metres (GT-valid pixels only,
            already scaled and clamped).

    Returns {abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3} as floats (a1..a3 are fractions in [0, 1]).

    >>> e = compute_depth_errors(np.array([2.0, 4.0]), np.array([2.0, 5.0]))
    >>> round(e["abs_rel"], 4), e["a1"], e["a2"]
    (0.125, 0.5, 1.0)
    """
    gt_t = torch.as_tensor(np.asarray(gt) if not isinstance(gt, torch.Tensor) else gt).double()
    pred_t = torch.as_tensor(np.asarray(pred) if not isinstance(pred, torch.Tensor) else pred).double()
    if gt_t.dim() != 1 or pred_t.shape != gt_t.shape:
        raise ValueError(f"gt and pred must be 1-D of equal length, got {tuple(gt_t.shape)} and {tuple(pred_t.shape)}")
    if gt_t.numel() == 0:
        raise ValueError("gt holds no valid pixel")
    if bool((gt_t <= 0).any()) or bool((pred_t <= 0).any()):
        raise ValueError("gt and pred must be positive depths (mask invalid pixels and clamp predictions first)")
    return {k: float(v) for k, v in _errors_torch(gt_t, pred_t).items()}


def garg_crop_mask(height: int, width: int, crop=GARG_CROP) -> np.ndarray:
    """(H, W) bool mask of the Garg crop, rows int(top H)..int(bottom H), columns int(left W)..int(right W)."""
    top, bottom, left, right = (np.array(crop) * [height, height, width, width]).astype(np.int32)
    mask = np.zeros((height, width), dtype=bool)
    mask[top:bottom, left:right] = True
    return mask


def resize_prediction(pred_depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Predicted depth (h, w) resized to the GT size (H, W).

    The *disparity* 1/depth is resized bilinearly, pixel-edge aligned (align_corners=False, docs/DESIGN.md; the
    same sampling as Monodepth2's cv2.resize with INTER_LINEAR, without antialiasing when shrinking):
    interpolating disparity keeps far pixels far at object edges.
    """
    pred_depth = np.asarray(pred_depth, dtype=np.float64)
    if pred_depth.ndim != 2:
        raise ValueError(f"pred_depth must be (h, w), got {pred_depth.shape}")
    h, w = size
    if pred_depth.shape == (h, w):
        return pred_depth
    disp = torch.from_numpy(1.0 / np.maximum(pred_depth, 1e-12))[None, None]
    disp = F.interpolate(disp, size=(h, w), mode="bilinear", align_corners=False, antialias=False)[0, 0].numpy()
    return 1.0 / np.maximum(disp, 1e-12)


def eigen_image_errors(gt_depth: np.ndarray, pred_depth: np.ndarray, scale_mode: str = "median",
                       crop=GARG_CROP, min_depth: float = MIN_DEPTH_M, max_depth: float = MAX_DEPTH_M) -> tuple[dict, float]:
    """Errors of one image under the Eigen protocol and the scale ratio used.

    Args:
        gt_depth: (H, W) GT depth in metres, 0 = no measurement.
        pred_depth: (h, w) predicted depth in metres (any size; resized to (H, W) by `resize_prediction`).
            For scale_mode "height" it must already be metric (the prediction scaled by h_c / h_t).
        scale_mode: "median" (ratio median(gt) / median(pred) over valid pixels), "height" (ratio 1, no GT
            used) or "none" (ratio 1).
        crop: (top, bottom, left, right) fractions, or None for the full image.

    Returns (errors dict, ratio). Raises ValueError when the image has no valid GT pixel.
    """
    if scale_mode not in SCALE_MODES:
        raise ValueError(f"scale_mode must be one of {SCALE_MODES}, got {scale_mode!r}")
    gt_depth = np.asarray(gt_depth, dtype=np.float64)
    if gt_depth.ndim != 2:
        raise ValueError(f"gt_depth must be (H, W), got {gt_depth.shape}")
    pred = resize_prediction(pred_depth, gt_depth.shape)
    valid = (gt_depth > min_depth) & (gt_depth < max_depth)
    if crop is not None:
        valid &= garg_crop_mask(*gt_depth.shape, crop)
    if not valid.any():
        raise ValueError("gt_depth has no valid pixel inside the crop and depth range")
    gt_v, pred_v = gt_depth[valid], pred[valid]
    ratio = float(np.median(gt_v) / np.median(pred_v)) if scale_mode == "median" else 1.0
    pred_v = np.clip(pred_v * ratio, min_depth, max_depth)
    return compute_depth_errors(gt_v, pred_v), ratio


def eigen_errors_by_mode(gt_depth: np.ndarray, raw_depth: np.ndarray,
                         metric_depth: np.ndarray | None = None) -> dict[str, tuple[dict, float]]:
    """One image scored in the project's two scale modes, as evaluate.py and training validation report them.

    Args:
        gt_depth: (H, W) GT depth in metres, 0 = no measurement.
        raw_depth: (h, w) the Depth-CNN's depth D, scored under `median` scaling.
        metric_depth: (h, w) the metric depth D h_c / h_t from the predicted camera height, scored as is
            (`height`); None (no Ground-CNN) leaves that mode out.

    Returns {mode: (errors, ratio)}. Raises ValueError when the image has no valid GT pixel.
    """
    scores = {"median": eigen_image_errors(gt_depth, raw_depth, "median")}
    if metric_depth is not None:
        scores["height"] = eigen_image_errors(gt_depth, metric_depth, "height")
    return scores


def evaluate_eigen_depth(gt_depths: Iterable[np.ndarray], pred_depths: Iterable[np.ndarray], scale_mode: str = "median",
                         crop=GARG_CROP) -> dict:
    """The Eigen protocol over a test set: per-image errors averaged over images.

    gt_depths, pred_depths: iterables of (H, W) GT and (h, w) predicted depth maps in metres, in the same
    order. Returns {abs_rel, ..., a3, images, ratio_median, ratio_std} (ratio_* over the per-image scale
    ratios; 1 and 0 for the `height` mode).
    """
    rows, ratios = [], []
    for k, (gt, pred) in enumerate(zip(gt_depths, pred_depths, strict=True)):
        try:
            errors, ratio = eigen_image_errors(gt, pred, scale_mode, crop)
        except ValueError as exc:
            raise ValueError(f"image {k}: {exc}") from exc
        rows.append([errors[m] for m in DEPTH_METRICS])
        ratios.append(ratio)
    if not rows:
        raise ValueError("no images to evaluate")
    return summarise_image_errors(rows, ratios)


def summarise_image_errors(rows, ratios) -> dict:
    """The Eigen protocol's summary of per-image errors: rows (N, 7) in DEPTH_METRICS order and the N
    per-image scale ratios -> {abs_rel, ..., a3, images, ratio_median, ratio_std} (plain means over images)."""
    mean = np.mean(np.asarray(rows, dtype=np.float64), axis=0)
    out = {m: float(v) for m, v in zip(DEPTH_METRICS, mean)}
    out.update(images=len(rows), ratio_median=float(np.median(ratios)), ratio_std=float(np.std(ratios)))
    return out
