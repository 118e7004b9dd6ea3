"""Validation metrics computed during training where the dataset has ground truth.

Depth errors (median and height scaling, scored per image by evaluation.depth's Eigen-protocol scorer,
the one evaluate.py uses), ego-motion error, ground-normal error (and the mean
signed pitch / roll offset, which shows a plane drifting away from the truth) and the dense
road-homography error, accumulated per image and reduced across processes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torchmetrics import Metric

from roadsfm.evaluation.depth import DEPTH_METRICS, eigen_errors_by_mode
from roadsfm.evaluation.ground import normal_angle_deg, normal_tilts_deg
from roadsfm.evaluation.homography import dense_homography_error
from roadsfm.geometry import plane_homography, rotation_angle


class TrainingValidationMetrics(Metric):
    """Sums of per-image errors; `compute()` returns means keyed as logged under `val/`."""

    full_state_update = False

    def __init__(self) -> None:
        super().__init__()
        for mode in ("median", "height"):
            for key in DEPTH_METRICS:
                self.add_state(f"depth_{mode}_{key}", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
            self.add_state(f"depth_{mode}_count", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        for name in ("pose_t", "pose_r", "normal", "pitch_bias", "roll_bias", "homography"):
            self.add_state(f"{name}_sum", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
            self.add_state(f"{name}_count", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")

    def _add(self, name: str, values: torch.Tensor) -> None:
        values = values.detach().double().flatten()
        values = values[torch.isfinite(values)]
        setattr(self, f"{name}_sum", getattr(self, f"{name}_sum") + values.sum())
        setattr(self, f"{name}_count", getattr(self, f"{name}_count") + values.numel())

    def _add_depth(self, mode: str, errors: Mapping[str, float]) -> None:
        for key in DEPTH_METRICS:
            name = f"depth_{mode}_{key}"
            setattr(self, name, getattr(self, name) + float(errors[key]))
        setattr(self, f"depth_{mode}_count", getattr(self, f"depth_{mode}_count") + 1)

    @torch.no_grad()
    def update(self, batch: Mapping[str, torch.Tensor], out: Mapping, frame_ids: Sequence[int], camera_height: float):
        """Accumulate the errors of one validation batch (sample dict of docs/DESIGN.md, outputs of forward)."""
        has = lambda key: key in batch and bool(torch.as_tensor(batch[key]).any())  # noqa: E731
        height = out.get("height")
        if has("has_depth_gt"):
            raw = out["raw_depth"][0].detach().float().cpu()
            for i in torch.nonzero(batch["has_depth_gt"].flatten()).flatten().tolist():
                metric = None if height is None else raw[i, 0] * (camera_height / float(height[i]))
                try:
                    scores = eigen_errors_by_mode(
                        batch["depth_gt"][i, 0].float().cpu().numpy(), raw[i, 0].numpy(),
                        None if metric is None else metric.numpy(),
                    )
                except ValueError:  # no GT pixel inside the crop and range: the image is left out, as in evaluate.py
                    continue
                for mode, (errors, _) in scores.items():
                    self._add_depth(mode, errors)
        if has("has_pose_gt"):
            sel = batch["has_pose_gt"].flatten().bool()
            gt_T = batch["pose_gt"][sel, 1:].double()
            pred_T = out["s_T_t"][sel].double()
            err = torch.linalg.solve(gt_T, pred_T)
            self._add("pose_t", (pred_T[..., :3, 3] - gt_T[..., :3, 3]).norm(dim=-1))
            self._add("pose_r", torch.rad2deg(rotation_angle(err[..., :3, :3])))
        if height is not None and has("has_plane_gt"):
            sel = batch["has_plane_gt"].flatten().bool()
            gt_n = batch["plane_gt"][sel, :3].double().cpu().numpy()
            pred_n = out["normal"][sel].double().cpu().numpy()
            self._add("normal", torch.from_numpy(normal_angle_deg(pred_n, gt_n)))
            (pred_pitch, pred_roll), (gt_pitch, gt_roll) = normal_tilts_deg(pred_n), normal_tilts_deg(gt_n)
            self._add("pitch_bias", torch.from_numpy(pred_pitch - gt_pitch))
            self._add("roll_bias", torch.from_numpy(pred_roll - gt_roll))
            if has("has_pose_gt"):
                both = sel & batch["has_pose_gt"].flatten().bool()
                K = batch["K"][both].double()
                H_gt = plane_homography(
                    K, batch["pose_gt"][both, 1].double(), batch["plane_gt"][both, :3].double(), batch["plane_gt"][both, 3].double()
                )
                H_pred = plane_homography(K, out["s_T_t"][both, 0].double(), out["normal"][both].double(), height[both].double())
                masks = batch["road_mask"][both, 0] > 0.5
                for j in range(H_gt.shape[0]):
                    if masks[j].any():
                        error = dense_homography_error(H_pred[j].cpu().numpy(), H_gt[j].cpu().numpy(), masks[j].cpu().numpy())
                        self._add("homography", torch.tensor(error))

    def compute(self) -> dict[str, torch.Tensor]:
        result = {}
        for mode in ("median", "height"):
            count = getattr(self, f"depth_{mode}_count")
            if count > 0:
                for key in DEPTH_METRICS:
                    result[f"depth/{mode}/{key}"] = (getattr(self, f"depth_{mode}_{key}") / count).float()
        names = {"pose_t": "pose/t_err_m", "pose_r": "pose/r_err_deg", "normal": "ground/normal_err_deg",
                 "pitch_bias": "ground/pitch_bias_deg", "roll_bias": "ground/roll_bias_deg", "homography": "homography/grid_err_px"}
        for state, key in names.items():
            count = getattr(self, f"{state}_count")
            if count > 0:
                result[key] = (getattr(self, f"{state}_sum") / count).float()
        return result
