"""Back-projection, projection and image warping under the project's pixel convention.

Pixel centres sit at integer coordinates (docs/DESIGN.md), so sampling uses
grid_sample with align_corners=True and x_n = 2 u / (W - 1) - 1, here and only here.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from kornia.geometry.linalg import transform_points

ALIGN_CORNERS = True  # pixel centres at integers: the normalised grid is corner-aligned
PROJECTION_EPS = 1e-6  # smallest z (metres) a projected point is divided by


def pixel_grid(height: int, width: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """Homogeneous pixel coordinates (H, W, 3): [..., 0] = u (column), [..., 1] = v (row), [..., 2] = 1."""
    v, u = torch.meshgrid(
        torch.arange(height, dtype=dtype, device=device), torch.arange(width, dtype=dtype, device=device), indexing="ij"
    )
    return torch.stack([u, v, torch.ones_like(u)], dim=-1)


def _check_image(x: torch.Tensor, name: str) -> None:
    if x.dim() != 4:
        raise ValueError(f"{name} must have shape (B, C, H, W), got {tuple(x.shape)}")


def backproject(depth: torch.Tensor, inv_K: torch.Tensor) -> torch.Tensor:
    """3D points (B, 3, H, W) in the camera frame from z-depth (B, 1, H, W) and inverse intrinsics (B, 3, 3)."""
    _check_image(depth, "depth")
    if depth.shape[1] != 1 or inv_K.shape != (depth.shape[0], 3, 3):
        raise ValueError(f"depth must be (B, 1, H, W) and inv_K (B, 3, 3), got {tuple(depth.shape)}, {tuple(inv_K.shape)}")
    b, _, h, w = depth.shape
    rays = inv_K @ pixel_grid(h, w, depth.dtype, depth.device).reshape(1, h * w, 3).transpose(1, 2)
    return (rays * depth.reshape(b, 1, h * w)).reshape(b, 3, h, w)


def project(points: torch.Tensor, K: torch.Tensor, s_T_t: torch.Tensor | None = None, eps: float = PROJECTION_EPS):
    """Pixels (B, H, W, 2) and depths (B, 1, H, W) of points (B, 3, H, W), moved by s_T_t (B, 4, 4) if given."""
    _check_image(points, "points")
    b, _, h, w = points.shape
    flat = points.reshape(b, 3, h * w).transpose(1, 2)
    if s_T_t is not None:
        if s_T_t.shape != (b, 4, 4):
            raise ValueError(f"s_T_t must have shape ({b}, 4, 4), got {tuple(s_T_t.shape)}")
        flat = transform_points(s_T_t, flat)
    cam = flat @ K.transpose(1, 2)
    z = cam[..., 2:3]
    pix = cam[..., :2] / z.clamp(min=eps)
    return pix.reshape(b, h, w, 2), z.transpose(1, 2).reshape(b, 1, h, w)


def pixels_to_grid(pix: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Pixel coordinates (..., 2) of an image of size (height, width) to grid_sample's [-1, 1] (align_corners=True)."""
    scale = pix.new_tensor([2.0 / max(width - 1, 1), 2.0 / max(height - 1, 1)])
    return pix * scale - 1.0


def sample_image(image: torch.Tensor, pix: torch.Tensor, mode: str = "bilinear", padding_mode: str = "border"):
    """Bilinear samples of image (B, C, Hs, Ws) at pixels pix (B, H, W, 2).

    Returns the samples (B, C, H, W) and a float mask (B, 1, H, W) of where pix lies inside the image.
    """
    _check_image(image, "image")
    if pix.dim() != 4 or pix.shape[-1] != 2 or pix.shape[0] != image.shape[0]:
        raise ValueError(f"pix must have shape (B, H, W, 2) with B = {image.shape[0]}, got {tuple(pix.shape)}")
    hs, ws = image.shape[-2:]
    grid = pixels_to_grid(pix, hs, ws).to(image.dtype)
    sampled = F.grid_sample(image, grid, mode=mode, padding_mode=padding_mode, align_corners=ALIGN_CORNERS)
    u, v = pix[..., 0], pix[..., 1]
    inside = (u >= 0) & (u <= ws - 1) & (v >= 0) & (v <= hs - 1)
    return sampled, inside.unsqueeze(1).to(image.dtype)


def warp_by_depth(source: torch.Tensor, depth: torch.Tensor, K: torch.Tensor, inv_K: torch.Tensor, s_T_t: torch.Tensor):
    """Synthesise the target view from `source` (B, C, H, W) with target depth (B, 1, H, W) and T_{t->s} (B, 4, 4).

    p_s ~ K (R D_t(p_t) K^-1 p_t + t). Returns (warped (B, C, H, W), valid (B, 1, H, W)),
    valid where the point lands inside the source image and in front of its camera.
    """
    pix, z = project(backproject(depth, inv_K), K, s_T_t)
    warped, inside = sample_image(source, pix)
    return warped, inside * (z > 1e-3).to(inside.dtype)


def warp_by_depths(sources: torch.Tensor, depths: torch.Tensor, K: torch.Tensor, inv_K: torch.Tensor, s_T_t: torch.Tensor):
    """Every source frame warped into the target view with each of several target depths, in one sampling call.

    The same p_s ~ K (R D_t(p_t) K^-1 p_t + t) as `warp_by_depth`, written as (K R K^-1 p_t) D_t + K t:
    the rays K R K^-1 p_t depend on the pose only, so they are built once per source, not once per depth
    (Monodepth2's four full-resolution scales share them). Sampling, the pixel convention and the
    `border` padding are `sample_image`'s.

    Args:
        sources: (B, S, C, H, W) the S source frames.
        depths: (B, N, 1, H, W) N target depth maps (e.g. one per decoder scale, at full resolution).
        K, inv_K: (B, 3, 3) intrinsics of these images and their inverse.
        s_T_t: (B, S, 4, 4) T_{t->s} for each source.

    Returns:
        (B, N, S, C, H, W): [:, n, j] is `warp_by_depth(sources[:, j], depths[:, n], K, inv_K, s_T_t[:, j])[0]`.
    """
    if sources.dim() != 5:
        raise ValueError(f"sources must have shape (B, S, C, H, W), got {tuple(sources.shape)}")
    b, s, c, h, w = sources.shape
    if depths.dim() != 5 or depths.shape[0] != b or depths.shape[2:] != (1, h, w):
        raise ValueError(f"depths must have shape ({b}, N, 1, {h}, {w}), got {tuple(depths.shape)}")
    if K.shape != (b, 3, 3) or inv_K.shape != (b, 3, 3):
        raise ValueError(f"K and inv_K must have shape ({b}, 3, 3), got {tuple(K.shape)}, {tuple(inv_K.shape)}")
    if s_T_t.shape != (b, s, 4, 4):
        raise ValueError(f"s_T_t must have shape ({b}, {s}, 4, 4), got {tuple(s_T_t.shape)}")
    n = depths.shape[1]
    K_s = K.unsqueeze(1)
    pixels = pixel_grid(h, w, K.dtype, K.device).reshape(h * w, 3).T
    rays = (K_s @ s_T_t[..., :3, :3] @ inv_K.unsqueeze(1)) @ pixels  # (B, S, 3, H W)
    offset = K_s @ s_T_t[..., :3, 3:]  # (B, S, 3, 1)
    cam = rays.unsqueeze(1) * depths.reshape(b, n, 1, 1, h * w) + offset.unsqueeze(1)  # (B, N, S, 3, H W)
    pix = cam[:, :, :, :2] / cam[:, :, :, 2:].clamp(min=PROJECTION_EPS)
    pix = pix.transpose(-1, -2).reshape(b * n * s, h, w, 2)
    # the sources repeated for each depth (no gradient flows into them): one grid_sample over B N S images
    flat = sources.unsqueeze(1).expand(b, n, s, c, h, w).reshape(b * n * s, c, h, w)
    warped, _ = sample_image(flat, pix)
    return warped.view(b, n, s, c, h, w)


def warp_by_homography(source: torch.Tensor, s_H_t: torch.Tensor, size: tuple[int, int] | None = None):
    """Synthesise the target view from `source` (B, C, Hs, Ws) through H_{t->s} (B, 3, 3): out(p) = source(H p).

    Returns (warped (B, C, H, W), valid (B, 1, H, W)) with (H, W) = size or the source size.
    """
    _check_image(source, "source")
    b = source.shape[0]
    if s_H_t.shape != (b, 3, 3):
        raise ValueError(f"s_H_t must have shape ({b}, 3, 3), got {tuple(s_H_t.shape)}")
    h, w = size if size is not None else source.shape[-2:]
    grid = pixel_grid(h, w, s_H_t.dtype, source.device)[..., :2].reshape(1, h * w, 2).expand(b, -1, -1)
    pix = transform_points(s_H_t, grid).reshape(b, h, w, 2)
    return sample_image(source, pix)
