"""Depth metrics: the standard error measures, the Eigen-split protocol (Garg crop, 1e-3..80 m, clamping,
`median` or `height` scale) and a torchmetrics Metric that averages them per image as that protocol does."""

from __future__ import annotations

from typing import Iterable

import cv2
import numpy as np
import torch
from torchmetrics import Metric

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

    The *disparity* 1/depth is resized bilinearly (cv2.INTER_LINEAR, pixel-edge aligned as in docs/DESIGN.md),
    as Monodepth2 resizes its disparity output: interpolating disparity keeps far pixels far at object edges.
    """
    pred_depth = np.asarray(pred_depth, dtype=np.float64)
    if pred_depth.ndim != 2:
        raise ValueError(f"pred_depth must be (h, w), got {pred_depth.shape}")
    h, w = size
    if pred_depth.shape == (h, w):
        return pred_depth
    disp = 1.0 / np.maximum(pred_depth, 1e-12)
    return 1.0 / np.maximum(cv2.resize(disp, (w, h), interpolation=cv2.INTER_LINEAR), 1e-12)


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


class DepthMetrics(Metric):
    """Eigen-style depth metrics accumulated per image: each image's errors are summed and the result is
    the sum over images / the number of images (also across DDP processes: states reduce by sum / cat).

    update(gt, pred, mask=None): gt, pred (B, 1, H, W) or (B, H, W) depths in metres at the same size
    (resize predictions first); mask optional bool of the same shape (e.g. a Garg crop). Pixels count where
    min_depth < gt < max_depth and mask. Predictions are scaled per image (scale_mode "median") or not
    ("height" / "none"), then clamped to [min_depth, max_depth]. Images without a valid pixel are skipped.
    compute() -> {abs_rel, ..., a3, images, ratio_median, ratio_std} as tensors.
    """

    full_state_update = False
    higher_is_better = False

    def __init__(self, scale_mode: str = "median", min_depth: float = MIN_DEPTH_M, max_depth: float = MAX_DEPTH_M, **kwargs):
        super().__init__(**kwargs)
        if scale_mode not in SCALE_MODES:
            raise ValueError(f"scale_mode must be one of {SCALE_MODES}, got {scale_mode!r}")
        self.scale_mode, self.min_depth, self.max_depth = scale_mode, min_depth, max_depth
        for name in DEPTH_METRICS:
            self.add_state(name, default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum")
        self.add_state("images", default=torch.tensor(0, dtype=torch.int64), dist_reduce_fx="sum")
        self.add_state("ratios", default=[], dist_reduce_fx="cat")

    def update(self, gt: torch.Tensor, pred: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        if gt.dim() == 4:
            if gt.shape[1] != 1:
                raise ValueError(f"gt must be (B, 1, H, W) or (B, H, W), got {tuple(gt.shape)}")
            gt = gt[:, 0]
        if pred.dim() == 4:
            pred = pred[:, 0]
        if gt.dim() != 3 or pred.shape != gt.shape:
            raise ValueError(f"gt and pred must be (B, 1, H, W) or (B, H, W) of equal shape, got {tuple(gt.shape)}, {tuple(pred.shape)}")
        if mask is not None:
            mask = mask[:, 0] if mask.dim() == 4 else mask
            if mask.shape != gt.shape:
                raise ValueError(f"mask must have the shape of gt {tuple(gt.shape)}, got {tuple(mask.shape)}")
        gt, pred = gt.detach().double(), pred.detach().double()
        valid = (gt > self.min_depth) & (gt < self.max_depth)
        if mask is not None:
            valid &= mask.bool()
        for b in range(gt.shape[0]):
            if not bool(valid[b].any()):
                continue
            g, p = gt[b][valid[b]], pred[b][valid[b]]
            # quantile(0.5) averages the two middle values as np.median does (torch.median takes the lower one)
            ratio = torch.quantile(g, 0.5) / torch.quantile(p, 0.5) if self.scale_mode == "median" else torch.ones((), dtype=g.dtype, device=g.device)
            p = torch.clamp(p * ratio, self.min_depth, self.max_depth)
            for name, value in _errors_torch(g, p).items():
                setattr(self, name, getattr(self, name) + value)
            self.images += 1
            self.ratios.append(ratio.reshape(1))

    def compute(self) -> dict[str, torch.Tensor]:
        n = self.images.clamp(min=1).double()
        out = {name: getattr(self, name) / n for name in DEPTH_METRICS}
        ratios = self.ratios
        if isinstance(ratios, list):
            ratios = torch.cat(ratios) if ratios else torch.ones(1, dtype=torch.float64)
        out.update(images=self.images, ratio_median=torch.quantile(ratios, 0.5), ratio_std=ratios.std(unbiased=False))
        return out
