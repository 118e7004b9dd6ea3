"""The scale step: metric depth from the Ground-CNN's camera height (mode `height`) or none; and the height
prior E_a that holds the step's gauge."""

from __future__ import annotations

import torch

SCALE_MODES = ("height", "none")


def depth_scale(height: torch.Tensor, camera_height: float, mode: str) -> torch.Tensor:
    """Per-image factor s (B,): h_c / h_t for mode `height`, ones for `none`.

    Args:
        height: (B,) the Ground-CNN's camera height h_t (metres, > 0).
        camera_height: the calibrated camera height h_c in metres.
        mode: one of SCALE_MODES.
    """
    if mode not in SCALE_MODES:
        raise ValueError(f"scale mode must be one of {SCALE_MODES}, got {mode!r}")
    if height.dim() != 1:
        raise ValueError(f"height must have shape (B,), got {tuple(height.shape)}")
    if mode == "none":
        return torch.ones_like(height)
    if camera_height <= 0:
        raise ValueError(f"camera_height must be positive (metres), got {camera_height}")
    return camera_height / height


def scaled_height(height: torch.Tensor, camera_height: float, mode: str) -> torch.Tensor:
    """The plane's height s h_t (B,) in the units of the scaled depth s D_t and of the translation the losses pair
    with it: h_c for every image in mode `height`, h_t for `none`.

    A length read off the road plane (road_step.road_steps) is in the units of the height it is given: given
    h_t, it is in the network's units, and s h_t makes it metric, as s D_t is.

    >>> [round(h, 4) for h in scaled_height(torch.tensor([1.3, 2.0]), 1.65, "height").tolist()]
    [1.65, 1.65]
    """
    return depth_scale(height, camera_height, mode) * height


def apply_scale(depth: torch.Tensor, height: torch.Tensor, camera_height: float, mode: str) -> torch.Tensor:
    """Depth used in every loss: s D_t with s = h_c / h_t per image (mode `height`), D_t for `none`.

    The gradient flows into h_t, which is what ties the depth scale to the camera height.

    Args:
        depth: (B, 1, H, W) depth D_t in the network's units.
        height: (B,) predicted camera height h_t.
        camera_height: calibrated h_c in metres.
        mode: "height" or "none".

    Returns:
        (B, 1, H, W) scaled depth.

    >>> apply_scale(torch.ones(1, 1, 2, 2), torch.tensor([2.0]), 1.0, "height")[0, 0, 0, 0].item()
    0.5
    """
    if mode not in SCALE_MODES:
        raise ValueError(f"scale mode must be one of {SCALE_MODES}, got {mode!r}")
    if depth.dim() != 4 or depth.shape[1] != 1:
        raise ValueError(f"depth must have shape (B, 1, H, W), got {tuple(depth.shape)}")
    if height.shape != (depth.shape[0],):
        raise ValueError(f"height must have shape ({depth.shape[0]},), got {tuple(height.shape)}")
    if mode == "none":
        return depth
    return depth * depth_scale(height, camera_height, mode).view(-1, 1, 1, 1)


def height_prior_loss(height: torch.Tensor, camera_height: float, sd_m: float) -> torch.Tensor:
    """E_a: ((mean_b h_t - h_c) / sd)^2, a Gaussian prior on the batch's mean camera height (not in the paper).

    Depth, h_t and every term but the homography's are unchanged if D and h_t are scaled together (s D with
    s = h_c / h_t is the same), so a small one-sided push on the depth, such as E_c's, walks h_t and D down
    together: long44's h_t went from 1.65 to 1.34 m while its metric depth stayed metric, and the homography's
    t / h_t then disagreed with the photometric loss's t by 1.23x. E_a holds that gauge where the calibration
    puts it. It bounds the batch's mean, not each frame's h_t: the per-frame heave stays the Ground-CNN's.

    Args:
        height: (B,) the Ground-CNN's camera height h_t in metres.
        camera_height: h_c, the calibrated height in metres.
        sd_m: the prior's standard deviation in metres (> 0).

    >>> round(height_prior_loss(torch.tensor([1.60, 1.60]), 1.65, 0.05).item(), 6)
    1.0
    """
    if height.dim() != 1 or height.numel() == 0:
        raise ValueError(f"height must have shape (B,) with B >= 1, got {tuple(height.shape)}")
    if not sd_m > 0:
        raise ValueError(f"sd_m must be > 0 metres, got {sd_m!r}")
    return ((height.float().mean() - camera_height) / sd_m) ** 2
