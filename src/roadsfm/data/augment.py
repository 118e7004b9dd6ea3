"""Monodepth2's colour augmentation: brightness, contrast, saturation factors in [0.8, 1.2] and a hue
shift in [-0.1, 0.1], applied in a random order, with probability 0.5, drawn once per sample and applied
identically to every frame of it (so that the photometric loss still compares like with like)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torchvision.transforms.v2 import functional as TF

# Monodepth2's ColorJitter ranges (trainer: brightness = contrast = saturation = 0.2, hue = 0.1) and probability
BRIGHTNESS = (0.8, 1.2)
CONTRAST = (0.8, 1.2)
SATURATION = (0.8, 1.2)
HUE = (-0.1, 0.1)
JITTER_PROBABILITY = 0.5


@dataclass(frozen=True)
class ColorJitterParams:
    """One draw: multiplicative factors, hue shift (fraction of the hue circle), order of the four ops
    (0 brightness, 1 contrast, 2 saturation, 3 hue)."""

    brightness: float
    contrast: float
    saturation: float
    hue: float
    order: tuple[int, int, int, int]


def draw_color_jitter(rng: np.random.Generator, p: float = JITTER_PROBABILITY,
                      brightness: tuple[float, float] = BRIGHTNESS, contrast: tuple[float, float] = CONTRAST,
                      saturation: tuple[float, float] = SATURATION,
                      hue: tuple[float, float] = HUE) -> ColorJitterParams | None:
    """Parameters of one jitter, or None (no jitter) with probability 1 - p."""
    if rng.random() >= p:
        return None
    return ColorJitterParams(
        brightness=float(rng.uniform(*brightness)),
        contrast=float(rng.uniform(*contrast)),
        saturation=float(rng.uniform(*saturation)),
        hue=float(rng.uniform(*hue)),
        order=tuple(int(i) for i in rng.permutation(4)),
    )


def apply_color_jitter(images: torch.Tensor, params: ColorJitterParams | None) -> torch.Tensor:
    """Jitter images (F, 3, H, W) float in [0, 1] with the same parameters for every frame; result clamped
    to [0, 1]. params None returns a copy."""
    if images.ndim != 4 or images.shape[1] != 3:
        raise ValueError(f"images must be (F, 3, H, W), got {tuple(images.shape)}")
    if not images.is_floating_point():
        raise ValueError(f"images must be float in [0, 1], got {images.dtype}")
    out = images.clone()
    if params is None:
        return out
    ops = (
        lambda x: TF.adjust_brightness(x, params.brightness),
        lambda x: TF.adjust_contrast(x, params.contrast),
        lambda x: TF.adjust_saturation(x, params.saturation),
        lambda x: TF.adjust_hue(x, params.hue),
    )
    for i in params.order:
        out = ops[i](out)
    return out.clamp_(0.0, 1.0)
