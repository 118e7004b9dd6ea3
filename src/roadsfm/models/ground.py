"""The Ground-CNN: a ResNet on the target image regressing residuals of the calibrated ground plane."""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from ..geometry import ground_plane_from_residuals
from .resnet import ResnetEncoder, check_input_downsample

# KITTI's calibrated plane for a level camera (METHOD.md): normal up (-y), camera 1.65 m above the road.
NORMAL_PRIOR = (0.0, -1.0, 0.0)
HEIGHT_PRIOR = 1.65
# Units of the head's raw outputs (dr, ds, dh): the residuals are raw * scale. A unit activation is
# 0.02 rad (1.15 deg) of pitch or roll and 5 cm of height, so the typical 1-2 deg pitch changes of a
# driving car (0.02-0.035 rad) and a few cm of suspension travel are O(1) outputs.
ANGLE_RESIDUAL_SCALE = 0.02
HEIGHT_RESIDUAL_SCALE = 0.05
HEAD_HIDDEN = 256


def grid_pool(features: torch.Tensor, grid: tuple[int, int]) -> torch.Tensor:
    """Mean of features (B, C, h, w) over each cell of a rows x cols grid -> (B, C * rows * cols); (1, 1) is
    global average pooling. The cells split h and w as torch.tensor_split does (the first ones one larger
    where they do not divide), fixed by the input's size, so the export traces it as plain slices."""
    rows, cols = grid
    if rows == cols == 1:
        return features.mean(dim=(2, 3))
    cells = [c.mean(dim=(2, 3)) for r in features.tensor_split(rows, dim=2) for c in r.tensor_split(cols, dim=3)]
    return torch.cat(cells, dim=1)


class GroundNet(nn.Module):
    """Ground-CNN: ResNet -> average pooling (global, or over a grid) -> Linear-ReLU-Linear -> (dr, ds, dh).

    The plane is N = R_x(dr) R_z(ds) N_bar, h = h_bar + dh (geometry.ground_plane_from_residuals),
    with N_bar, h_bar the fixed calibrated prior. The head's last layer starts at zero (weights
    and bias), so an untrained network returns the prior exactly.

    Args:
        input_downsample: average-pool the image by this integer factor before the encoder
            (1 = the paper's full resolution). The plane is one global quantity, so a coarser
            input is a cheap option when training time matters.
        learn_mounting: add one learned residual (dr rad, ds rad, dh m), shared by every frame, to
            the head's: the camera's mounting against the calibration, a property of the car. It is
            a parameter in natural units (Adam moves it up to lr rad a step, 0.006 deg at 1e-4),
            where a constant through the head's last layer moves at most lr * angle_scale a step.
            It starts at zero, so the prior stays exact at initialisation.
        pool_grid: (rows, cols) of the average pooling before the head. (1, 1) is the paper's global
            pooling (METHOD.md). Global pooling keeps how much of the image is road or sky, which moves
            with the pitch, but not where: a roll of half a degree tilts the horizon by a pixel or two
            across the image and changes no pooled average much. Cells side by side (e.g. (1, 4)) keep
            the left/right layout for the head (BENCHMARKS.md, issue 9 D).

    forward(image (B, 3, H, W) in [0, 1], per_frame_gradient=True) -> dict of float32 tensors:
        normal (B, 3) unit, in the camera frame; height (B,) metres;
        residuals (B, 3) (dr rad, ds rad, dh m), the mounting included.
        per_frame_gradient=False runs the encoder and head without gradient: only the mounting trains.
        In training mode without that gradient, a head whose last layer is still all zero (held since
        initialisation) gives zero residuals for any image, and the encoder is skipped: the same outputs,
        and a float32 quickstart step 7 % shorter on an AVX2 CPU (BENCHMARKS.md, issue 10).
    """

    def __init__(
        self,
        num_layers: int = 18,
        pretrained: bool = False,
        normal_prior: tuple[float, float, float] = NORMAL_PRIOR,
        height_prior: float = HEIGHT_PRIOR,
        angle_scale: float = ANGLE_RESIDUAL_SCALE,
        height_scale: float = HEIGHT_RESIDUAL_SCALE,
        input_downsample: int = 1,
        weights_path: str | None = None,
        learn_mounting: bool = False,
        pool_grid: Sequence[int] = (1, 1),
    ):
        super().__init__()
        prior = torch.as_tensor(normal_prior, dtype=torch.float32)
        if prior.shape != (3,) or abs(prior.norm().item() - 1.0) > 1e-4:
            raise ValueError(f"normal_prior must be a unit 3-vector, got {normal_prior}")
        if height_prior <= 0:
            raise ValueError(f"height_prior must be positive (metres above the road), got {height_prior}")
        self.input_downsample = check_input_downsample(input_downsample)
        grid = tuple(pool_grid) if isinstance(pool_grid, Sequence) and not isinstance(pool_grid, str) else ()
        if len(grid) != 2 or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in grid):
            raise ValueError(f"pool_grid must be two positive integers (rows, cols), got {pool_grid!r}")
        self.pool_grid = grid
        self.encoder = ResnetEncoder(num_layers, pretrained, num_input_images=1, weights_path=weights_path)
        channels = self.encoder.num_ch_enc[-1] * grid[0] * grid[1]
        self.head = nn.Sequential(nn.Linear(channels, HEAD_HIDDEN), nn.ReLU(inplace=True), nn.Linear(HEAD_HIDDEN, 3))
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)
        self.register_buffer("normal_prior", prior)
        self.height_prior = float(height_prior)
        self.register_buffer("residual_scale", torch.tensor([angle_scale, angle_scale, height_scale]), persistent=False)
        # (dr, ds, dh) of the car's mounting; None keeps the paper's per-frame residuals alone
        self.mounting = nn.Parameter(torch.zeros(3)) if learn_mounting else None

    def forward(self, image: torch.Tensor, per_frame_gradient: bool = True) -> dict[str, torch.Tensor]:
        if image.dim() != 4 or image.shape[1] != 3:
            raise ValueError(f"image must have shape (B, 3, H, W), got {tuple(image.shape)}")
        rows, cols = self.feature_size(image.shape[2], image.shape[3])
        if rows < self.pool_grid[0] or cols < self.pool_grid[1]:
            # checked from the sizes, so that a held forward, which skips the encoder, refuses it too
            raise ValueError(f"pool_grid {self.pool_grid} has more cells than the encoder's {rows}x{cols} "
                             f"feature map for a {image.shape[2]}x{image.shape[3]} input")
        gradient = per_frame_gradient and torch.is_grad_enabled()
        if self.training and not gradient and self._head_is_zero():
            # A held head at its zero start (the warm-up): the per-frame residuals are zero whatever the
            # features, so the encoder is not run. Its BatchNorm statistics start moving when the head does.
            residuals = self.residual_scale.new_zeros((image.shape[0], 3))  # float32, on the network's device
        else:
            with torch.set_grad_enabled(gradient):
                pooled = grid_pool(self.features(image), self.pool_grid)
                # float32 residuals: in bf16 the height 1.65 m would be resolved only to about 8 mm.
                residuals = self.head(pooled).float() * self.residual_scale
        if self.mounting is not None:
            residuals = residuals + self.mounting
        return self.plane(residuals)

    def _head_is_zero(self) -> bool:
        last = self.head[-1]
        return not (bool(last.weight.any()) or bool(last.bias.any()))

    def feature_size(self, height: int, width: int) -> tuple[int, int]:
        """(rows, cols) of the encoder's deepest feature map for a height x width input: the input
        downsampling floors, and each of the ResNet's five stride-2 stages (padded convolutions and max
        pooling) gives ceil(n / 2), so the map is ceil(n / 32) of the downsampled size."""
        return tuple(-(-(n // self.input_downsample) // 32) for n in (height, width))

    def features(self, image: torch.Tensor) -> torch.Tensor:
        """The encoder's deepest feature map (B, C, H/32, W/32) of image (B, 3, H, W) in [0, 1], before the
        pooling: what the head reads (evaluation/readout.py asks what it holds)."""
        if self.input_downsample > 1:
            image = F.avg_pool2d(image, self.input_downsample)
        return self.encoder(image)[-1]

    def plane(self, residuals: torch.Tensor) -> dict[str, torch.Tensor]:
        """The forward's outputs for residuals (B, 3) (dr rad, ds rad, dh m, the mounting included): the
        prior turned and shifted by them."""
        # Outside autocast: its bf16 matmul would round the rotated normal to about 3 significant digits.
        with torch.autocast(device_type=residuals.device.type, enabled=False):
            normal, height = ground_plane_from_residuals(residuals, self.normal_prior, self.height_prior)
        return {"normal": normal, "height": height, "residuals": residuals}
