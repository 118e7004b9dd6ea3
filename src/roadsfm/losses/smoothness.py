"""Edge-aware smoothness of mean-normalised disparity (Monodepth2, the paper's E_s)."""

from __future__ import annotations

import torch

# Guards the per-image normalisation d / mean(d) (Monodepth2 uses 1e-7).
MEAN_EPS = 1e-7


def smoothness_loss(disp: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """mean |dx d*| exp(-|dx I|) + mean |dy d*| exp(-|dy I|), d* = d / mean(d) per image.

    |dx I| is the channel mean of the absolute horizontal difference of the image, so the
    penalty fades across image edges, where depth edges are expected. Forward differences;
    the caller divides the result by 2^scale (Monodepth2).

    Args:
        disp: (B, 1, h, w) disparity (any positive scale: it is normalised away).
        image: (B, C, h, w) the image at the disparity's resolution, in [0, 1].

    Returns:
        scalar loss.

    >>> float(smoothness_loss(torch.ones(1, 1, 4, 4), torch.rand(1, 3, 4, 4)))
    0.0
    """
    if disp.dim() != 4 or disp.shape[1] != 1:
        raise ValueError(f"disp must have shape (B, 1, h, w), got {tuple(disp.shape)}")
    if image.dim() != 4 or image.shape[0] != disp.shape[0] or image.shape[-2:] != disp.shape[-2:]:
        b, _, h, w = disp.shape
        raise ValueError(f"image must have shape ({b}, C, {h}, {w}), got {tuple(image.shape)}")
    d = disp / (disp.mean(dim=(2, 3), keepdim=True) + MEAN_EPS)
    dx_d = (d[..., :, 1:] - d[..., :, :-1]).abs()
    dy_d = (d[..., 1:, :] - d[..., :-1, :]).abs()
    dx_i = (image[..., :, 1:] - image[..., :, :-1]).abs().mean(dim=1, keepdim=True)
    dy_i = (image[..., 1:, :] - image[..., :-1, :]).abs().mean(dim=1, keepdim=True)
    return (dx_d * torch.exp(-dx_i)).mean() + (dy_d * torch.exp(-dy_i)).mean()
