"""The road homography loss E_h: L1 between I_t and the source warped by H_{t->s}, on the road mask."""

from __future__ import annotations

from typing import NamedTuple

import torch

from ..geometry import warp_by_homography


class HomographyLossOutput(NamedTuple):
    """loss (scalar), warped (B, 3, H, W) source seen through H, weight (B, 1, H, W) pixels used.

    Unpacks as `loss, warped, weight = homography_loss(...)`. `num_pixels` says how many pixels
    the mean used: 0 means the loss is a zero (with gradient) because nothing was masked in, which
    the caller should log rather than mistake for a perfect fit.
    """

    loss: torch.Tensor
    warped: torch.Tensor
    weight: torch.Tensor

    @property
    def num_pixels(self) -> torch.Tensor:
        return self.weight.sum()


def homography_loss(
    target: torch.Tensor,
    source: torch.Tensor,
    s_H_t: torch.Tensor,
    road_mask: torch.Tensor,
    sample_valid: torch.Tensor | None = None,
) -> HomographyLossOutput:
    """Mean |I_t - I_s(H p)| over road pixels of the target whose warp lands inside the source.

    Args:
        target: (B, C, H, W) target frame I_t in [0, 1].
        source: (B, C, H, W) source frame I_s.
        s_H_t: (B, 3, 3) H_{t->s} in pixels of these images (p_s ~ H p_t), float32 or float64.
        road_mask: (B, 1, H, W) road mask M_t of the target frame, {0, 1} (or soft weights).
        sample_valid: optional (B,) bool; False drops the sample (no road mask for it).

    Returns:
        HomographyLossOutput(loss, warped, weight): the mean over masked pixels and channels
        of the whole batch; weight = road mask x inside-source x sample_valid. With no pixel
        masked in, loss is 0 computed from the warp (so it still carries a zero gradient) and
        `num_pixels` is 0.
    """
    if target.dim() != 4:
        raise ValueError(f"target must have shape (B, C, H, W), got {tuple(target.shape)}")
    b, _, h, w = target.shape
    if source.shape != target.shape:
        raise ValueError(f"source must have the shape of target {tuple(target.shape)}, got {tuple(source.shape)}")
    if s_H_t.shape != (b, 3, 3):
        raise ValueError(f"s_H_t must have shape ({b}, 3, 3), got {tuple(s_H_t.shape)}")
    if road_mask.shape != (b, 1, h, w):
        raise ValueError(f"road_mask must have shape ({b}, 1, {h}, {w}), got {tuple(road_mask.shape)}")
    if sample_valid is not None and sample_valid.shape != (b,):
        raise ValueError(f"sample_valid must have shape ({b},), got {tuple(sample_valid.shape)}")
    # Outside autocast: a bf16 warping grid would be off by pixels (METHOD.md).
    with torch.autocast(device_type=target.device.type, enabled=False):
        dtype = torch.promote_types(source.dtype, torch.float32)
        warped, inside = warp_by_homography(source.to(dtype), s_H_t.to(torch.promote_types(s_H_t.dtype, torch.float32)))
        weight = road_mask.to(warped.dtype) * inside
        if sample_valid is not None:
            weight = weight * sample_valid.to(weight.dtype).view(b, 1, 1, 1)
        l1 = (warped - target.to(dtype)).abs().mean(dim=1, keepdim=True)
        # sum / max(count, 1): the mean over masked pixels, and an exact 0 tied to the graph when none are.
        loss = (l1 * weight).sum() / weight.sum().clamp(min=1.0)
    return HomographyLossOutput(loss, warped, weight)
