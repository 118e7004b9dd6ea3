"""The ground plane and the parameter-free homography layer.

Plane in the camera frame at t: N^T P + h = 0, N a unit normal pointing up
(about (0, -1, 0) for a level camera), h > 0 the camera height (METHOD.md).
"""

from __future__ import annotations

import math

import torch

# The plane's two tilts (evaluation.ground.normal_tilts_deg): pitch towards the optical axis, roll sideways.
TILTS = ("pitch", "roll")


def _check(x: torch.Tensor, shape: tuple, name: str) -> None:
    """Raise a ValueError naming `name` unless x.shape matches `shape` (None = any size)."""
    if x.dim() != len(shape) or any(s is not None and s != d for s, d in zip(shape, x.shape)):
        raise ValueError(f"{name} must have shape {tuple('B' if s is None else s for s in shape)}, got {tuple(x.shape)}")


def rotation_x(angle: torch.Tensor) -> torch.Tensor:
    """Rotations (B, 3, 3) about the camera x axis (pitch) by angle (B,) radians."""
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(angle), torch.zeros_like(angle)
    return torch.stack([one, zero, zero, zero, c, -s, zero, s, c], dim=-1).reshape(*angle.shape, 3, 3)


def rotation_z(angle: torch.Tensor) -> torch.Tensor:
    """Rotations (B, 3, 3) about the camera z axis (roll) by angle (B,) radians."""
    c, s = torch.cos(angle), torch.sin(angle)
    one, zero = torch.ones_like(angle), torch.zeros_like(angle)
    return torch.stack([c, -s, zero, s, c, zero, zero, zero, one], dim=-1).reshape(*angle.shape, 3, 3)


def ground_plane_from_residuals(
    residuals: torch.Tensor, normal_prior: torch.Tensor, height_prior: float | torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The Ground-CNN's plane: N = R_x(dr) R_z(ds) N_bar, h = h_bar + dh.

    Args:
        residuals: (B, 3) the network's (dr, ds, dh): pitch and roll in radians, height in metres.
        normal_prior: (3,) or (B, 3) the calibrated unit normal N_bar in the camera frame.
        height_prior: the calibrated camera height h_bar in metres (float, () or (B,)).

    Returns:
        normal (B, 3) unit normals and height (B,) in metres.

    >>> n, h = ground_plane_from_residuals(torch.zeros(1, 3), torch.tensor([0., -1., 0.]), 1.65)
    >>> n.tolist(), round(h.item(), 4)
    ([[0.0, -1.0, 0.0]], 1.65)
    """
    _check(residuals, (None, 3), "residuals")
    prior = torch.as_tensor(normal_prior, dtype=residuals.dtype, device=residuals.device)
    if prior.shape not in ((3,), (residuals.shape[0], 3)):
        raise ValueError(f"normal_prior must have shape (3,) or (B, 3), got {tuple(prior.shape)}")
    prior = prior.expand(residuals.shape[0], 3)
    R = rotation_x(residuals[:, 0]) @ rotation_z(residuals[:, 1])
    normal = (R @ prior.unsqueeze(-1)).squeeze(-1)
    height = torch.as_tensor(height_prior, dtype=residuals.dtype, device=residuals.device) + residuals[:, 2]
    return normal, height


def plane_homography(K: torch.Tensor, s_T_t: torch.Tensor, normal: torch.Tensor, height: torch.Tensor) -> torch.Tensor:
    """The road homography H_{t->s} = K (R - t N^T / h) K^-1, so that p_s ~ H p_t.

    Derivation: a point P of the plane N^T P + h = 0 (camera frame t) satisfies
    -N^T P / h = 1, hence P_s = R P + t = (R - t N^T / h) P.

    Args:
        K: (B, 3, 3) intrinsics in pixels (the same camera in both views).
        s_T_t: (B, 4, 4) T_{t->s}, maps points of frame t into frame s.
        normal: (B, 3) plane normal N in frame t.
        height: (B,) plane offset h in frame t (camera height, metres, > 0).

    Returns:
        (B, 3, 3) homographies mapping pixels of frame t to pixels of frame s.

    >>> K = torch.tensor([[[100., 0, 50], [0, 100, 20], [0, 0, 1]]])
    >>> T = torch.eye(4)[None]
    >>> torch.allclose(plane_homography(K, T, torch.tensor([[0., -1, 0]]), torch.tensor([1.5])), torch.eye(3))
    True
    """
    _check(K, (None, 3, 3), "K")
    batch = K.shape[0]
    _check(s_T_t, (batch, 4, 4), "s_T_t")
    _check(normal, (batch, 3), "normal")
    _check(height, (batch,), "height")
    R = s_T_t[:, :3, :3]
    t = s_T_t[:, :3, 3:4]
    euclidean = R - (t @ normal.unsqueeze(1)) / height.view(batch, 1, 1)
    return K @ euclidean @ torch.linalg.inv(K)


PARALLEL_RAY = 1e-6  # |N^T K^-1 p| below which plane_depth treats a ray as parallel to the plane


def plane_depth(inv_K: torch.Tensor, normal: torch.Tensor, height: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Depth (B, 1, H, W) of the plane N^T P + h = 0 seen through each pixel; inf where the ray misses it.

    For the ray P = z K^-1 p: z = -h / (N^T K^-1 p), valid where positive. A ray within
    PARALLEL_RAY of parallel to the plane (|N^T K^-1 p| below it: a depth beyond 1,650 km for
    h = 1.65 m) counts as a miss, and is divided by nothing: a ray exactly parallel (a pixel row on
    the horizon) would give inf, whose gradient 0 * h / 0^2 is NaN for the plane even where the depth
    is masked out. That NaN once reached the Ground-CNN's weights in training (BENCHMARKS.md, issue 9 D).
    """
    from .warp import pixel_grid  # local import: warp imports nothing from here

    _check(inv_K, (None, 3, 3), "inv_K")
    height_px, width_px = size
    rays = inv_K @ pixel_grid(height_px, width_px, inv_K.dtype, inv_K.device).reshape(1, -1, 3).transpose(1, 2)
    denom = (normal.unsqueeze(1) @ rays).squeeze(1)
    meets = denom.abs() > PARALLEL_RAY
    z = -height.view(-1, 1) / torch.where(meets, denom, torch.ones_like(denom))
    z = torch.where(meets & (z > 0), z, torch.full_like(z, float("inf")))
    return z.reshape(-1, 1, height_px, width_px)


def tilt_normals(normal: torch.Tensor, offset_deg: float, tilt: str = "pitch") -> torch.Tensor:
    """Normals (B, 3) turned so that one of their tilts (evaluation.ground.normal_tilts_deg) grows by
    offset_deg: pitch atan2(N_z, -N_y) by a turn about the camera x axis (exact for N_x = 0), roll
    atan2(N_x, -N_y) by a turn about its z axis (exact for N_z = 0). Unit length is kept."""
    if normal.dim() != 2 or normal.shape[1] != 3:
        raise ValueError(f"normal must have shape (B, 3), got {tuple(normal.shape)}")
    if tilt not in TILTS:
        raise ValueError(f"tilt must be one of {TILTS}, got {tilt!r}")
    angle = torch.full((normal.shape[0],), math.radians(offset_deg), dtype=normal.dtype, device=normal.device)
    R = rotation_x(-angle) if tilt == "pitch" else rotation_z(angle)
    return (R @ normal.unsqueeze(-1)).squeeze(-1)
