"""The road's bird's-eye view: inverse perspective mapping of an image through a ground plane.

The BEV is a metric grid on the plane N^T P + h = 0 (camera frame, METHOD.md). Its axes: x lateral,
the camera's x axis projected onto the plane (right positive); z forward, N x e_x (the optical axis
projected onto the plane for a level camera); origin at the foot of the camera, -h N. Row 0 is the far
edge, so that the near road is at the bottom as a driver sees it; column 0 is the left edge. The centre of
BEV pixel (row i, column j) is x = x_min + (j + 1/2) r, z = z_max - (i + 1/2) r for r metres a pixel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .warp import sample_image

# A point of the plane must be this far in front of the camera (metres along its optical axis) to be seen.
MIN_FORWARD_DEPTH = 1e-3


@dataclass(frozen=True)
class BevGrid:
    """The metric extent of a bird's-eye view: x_range (left, right) and z_range (near, far) in metres,
    `resolution` metres a pixel."""

    x_range: tuple[float, float] = (-10.0, 10.0)
    z_range: tuple[float, float] = (3.0, 40.0)
    resolution: float = 0.05

    def __post_init__(self) -> None:
        (x0, x1), (z0, z1) = self.x_range, self.z_range
        if not (x0 < x1 and z0 < z1):
            raise ValueError(f"BEV ranges must be (low, high) pairs, got x_range={self.x_range}, z_range={self.z_range}")
        if not self.resolution > 0:
            raise ValueError(f"BEV resolution must be > 0 metres a pixel, got {self.resolution}")

    @property
    def size(self) -> tuple[int, int]:
        """(rows, columns) of the view."""
        (x0, x1), (z0, z1) = self.x_range, self.z_range
        return math.ceil(round((z1 - z0) / self.resolution, 6)), math.ceil(round((x1 - x0) / self.resolution, 6))

    def cell_centres(self, dtype=torch.float32, device=None) -> torch.Tensor:
        """(rows, columns, 2) metric (x, z) of each pixel's centre on the plane."""
        rows, cols = self.size
        x = self.x_range[0] + (torch.arange(cols, dtype=dtype, device=device) + 0.5) * self.resolution
        z = self.z_range[1] - (torch.arange(rows, dtype=dtype, device=device) + 0.5) * self.resolution
        zz, xx = torch.meshgrid(z, x, indexing="ij")
        return torch.stack([xx, zz], dim=-1)

    def column_of(self, x: float) -> float:
        """The (fractional) column index whose centre is at lateral offset x metres."""
        return (x - self.x_range[0]) / self.resolution - 0.5

    def row_of(self, z: float) -> float:
        """The (fractional) row index whose centre is at forward distance z metres."""
        return (self.z_range[1] - z) / self.resolution - 0.5


def road_frame(normal: torch.Tensor, height: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Origin (B, 3), lateral axis e_x (B, 3) and forward axis e_z (B, 3) of the BEV on the plane of each
    unit normal (B, 3) and height (B,), all in the camera frame (see the module docstring)."""
    if normal.dim() != 2 or normal.shape[1] != 3 or height.shape != normal.shape[:1]:
        raise ValueError(f"normal must be (B, 3) and height (B,), got {tuple(normal.shape)} and {tuple(height.shape)}")
    x_axis = torch.zeros_like(normal)
    x_axis[:, 0] = 1.0
    e_x = x_axis - (normal * x_axis).sum(-1, keepdim=True) * normal
    e_x = e_x / e_x.norm(dim=-1, keepdim=True)
    e_z = torch.linalg.cross(normal, e_x)
    return -height.unsqueeze(-1) * normal, e_x, e_z


def bev_pixels(K: torch.Tensor, normal: torch.Tensor, height: torch.Tensor, grid: BevGrid) -> tuple[torch.Tensor, torch.Tensor]:
    """Image pixels (B, rows, cols, 2) of each BEV cell's centre and a bool mask (B, rows, cols) of the cells
    in front of the camera, for intrinsics K (B, 3, 3) of the image and planes normal (B, 3), height (B,)."""
    if K.dim() != 3 or K.shape[1:] != (3, 3) or K.shape[0] != normal.shape[0]:
        raise ValueError(f"K must have shape ({normal.shape[0]}, 3, 3), got {tuple(K.shape)}")
    origin, e_x, e_z = road_frame(normal, height)
    xz = grid.cell_centres(normal.dtype, normal.device)  # (rows, cols, 2)
    points = (origin[:, None, None] + xz[None, ..., :1] * e_x[:, None, None] + xz[None, ..., 1:] * e_z[:, None, None])
    projected = torch.einsum("bij,bhwj->bhwi", K, points)
    depth = projected[..., 2]
    front = depth > MIN_FORWARD_DEPTH
    pix = projected[..., :2] / torch.where(front, depth, torch.ones_like(depth)).unsqueeze(-1)
    return pix, front


def bird_eye_view(image: torch.Tensor, K: torch.Tensor, normal: torch.Tensor, height: torch.Tensor,
                  grid: BevGrid) -> tuple[torch.Tensor, torch.Tensor]:
    """The BEV (B, C, rows, cols) of image (B, C, H, W) with intrinsics K (B, 3, 3) through the plane
    (normal (B, 3), height (B,)), and its float mask (B, 1, rows, cols) of cells seen in the image; cells
    behind the camera or outside the image are 0 (black)."""
    pix, front = bev_pixels(K.to(normal.dtype), normal, height, grid)
    sampled, inside = sample_image(image, pix.to(image.dtype), padding_mode="zeros")
    valid = inside * front.unsqueeze(1).to(inside.dtype)
    return sampled * valid, valid
