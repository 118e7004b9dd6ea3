"""Pictures for people: colour maps and the validation panels sent to whichever logger is on."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch

from roadsfm.atomic import atomic_path
from roadsfm.geometry import plane_homography, warp_by_homography


def colorize(values: np.ndarray, cmap: str = "magma", vmin: float | None = None, vmax: float | None = None) -> np.ndarray:
    """(H, W) float array -> (H, W, 3) uint8 through a matplotlib colour map; robust 5-95 % range by default."""
    import matplotlib

    values = np.asarray(values, dtype=np.float64)
    finite = values[np.isfinite(values)]
    lo = vmin if vmin is not None else (np.percentile(finite, 5) if finite.size else 0.0)
    hi = vmax if vmax is not None else (np.percentile(finite, 95) if finite.size else 1.0)
    scaled = np.clip((values - lo) / max(hi - lo, 1e-12), 0.0, 1.0)
    scaled[~np.isfinite(values)] = 0.0
    return (matplotlib.colormaps[cmap](scaled)[..., :3] * 255).astype(np.uint8)


def to_uint8(image: torch.Tensor) -> np.ndarray:
    """(3, H, W) or (1, H, W) float tensor in [0, 1] -> (H, W, 3) uint8."""
    array = image.detach().float().cpu().clamp(0, 1).numpy()
    if array.shape[0] == 1:
        array = np.repeat(array, 3, axis=0)
    return (array.transpose(1, 2, 0) * 255 + 0.5).astype(np.uint8)


@torch.no_grad()
def validation_panels(batch: Mapping[str, torch.Tensor], out: Mapping) -> dict[str, np.ndarray]:
    """Panels for the first sample of a validation batch: image + disparity, homography-warped road, road mask."""
    target = batch["image"][0, 0]
    disp = out["disp"][0][0, 0].float().cpu().numpy()
    panels = {"depth": np.concatenate([to_uint8(target), colorize(disp)], axis=0)}
    mask = batch["road_mask"][0].float()
    panels["road_mask"] = to_uint8(mask)
    if out.get("normal") is not None:
        H = plane_homography(
            batch["K"][:1].float(), out["s_T_t"][:1, 0], out["normal"][:1], out["height"][:1]
        )
        warped, _ = warp_by_homography(batch["image"][:1, 1].float(), H)
        road_target = to_uint8(target.float() * mask)
        road_warped = to_uint8(warped[0] * mask)
        error = colorize((warped[0] - target.float()).abs().mean(0).cpu().numpy() * mask[0].cpu().numpy(), "inferno", 0, 0.3)
        panels["homography"] = np.concatenate([road_target, road_warped, error], axis=0)
    return panels


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 RGB image as PNG atomically (temporary file, then rename)."""
    import cv2

    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(image[..., ::-1])):
            raise OSError(f"could not write image {path}")
    return path


def log_images(logger, prefix: str, panels: Mapping[str, np.ndarray], step: int) -> None:
    """Send panels to the logger: wandb images, TensorBoard images, or PNG files beside a CSV log."""
    if logger is None or not panels:
        return
    from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger, WandbLogger

    if isinstance(logger, WandbLogger):
        import wandb

        logger.experiment.log({f"{prefix}/{k}": wandb.Image(v) for k, v in panels.items()}, step=step)
    elif isinstance(logger, TensorBoardLogger):
        for k, v in panels.items():
            logger.experiment.add_image(f"{prefix}/{k}", v, global_step=step, dataformats="HWC")
    elif isinstance(logger, CSVLogger):
        for k, v in panels.items():
            write_png(Path(logger.log_dir) / "images" / f"{prefix}_{k}_step{step:07d}.png", v)
