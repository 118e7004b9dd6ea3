"""A textured road plane seen from two camera poses, with its exact homography: test and benchmark
material for the homography metrics, baselines and validation pairs (no dependence on the data package)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from ..geometry import kitti_like_intrinsics, plane_homography, resize_intrinsics

# KITTI-like camera height (METHOD.md: about 1.65 m) and the road's half width in metres.
CAMERA_HEIGHT_M = 1.65
ROAD_HALF_WIDTH_M = 4.0
ROAD_MAX_DEPTH_M = 60.0
# Each frame is rendered SUPERSAMPLE times larger and area-averaged down, against texture aliasing.
SUPERSAMPLE = 3
# Texture: TEXELS_PER_M samples per metre over X in [-TEXTURE_HALF_M, +], Z in [0, TEXTURE_DEPTH_M].
TEXELS_PER_M = 20
TEXTURE_HALF_M = 12.0
TEXTURE_DEPTH_M = 90.0


@dataclass
class RoadPair:
    """Frames t and s (H, W, 3) uint8, road mask of t (H, W) bool, K (3, 3), s_T_t (4, 4), plane (N, h) of
    frame t and the exact s_H_t (p_s ~ H p_t) of the road."""

    image_t: np.ndarray
    image_s: np.ndarray
    road_mask_t: np.ndarray
    road_mask_s: np.ndarray
    K: np.ndarray
    s_T_t: np.ndarray
    normal: np.ndarray
    height: float
    H: np.ndarray


def _texture(rng: np.random.Generator) -> np.ndarray:
    """Asphalt-like texture (float32, 0..1): multi-scale noise with bright lane dashes."""
    h, w = int(TEXTURE_DEPTH_M * TEXELS_PER_M), int(2 * TEXTURE_HALF_M * TEXELS_PER_M)
    tex = np.zeros((h, w), np.float32)
    for cell, amp in ((4, 0.5), (10, 0.3), (30, 0.2)):
        small = rng.random((h // cell + 1, w // cell + 1)).astype(np.float32)
        tex += amp * cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)[:h, :w]
    tex = 0.1 + 0.8 * (tex - tex.min()) / (np.ptp(tex) + 1e-9)
    for x_m in (-1.8, 1.8):  # dashed lane markings
        c = int((x_m + TEXTURE_HALF_M) * TEXELS_PER_M)
        for z0 in np.arange(0, TEXTURE_DEPTH_M, 6.0):
            r = int(z0 * TEXELS_PER_M)
            tex[r:r + 3 * TEXELS_PER_M, c - 2:c + 3] = 0.95
    return tex


def _render(tex: np.ndarray, K: np.ndarray, size: tuple[int, int], R: np.ndarray, t: np.ndarray,
            normal: np.ndarray, height: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Image and road mask of the camera with P_cam = R P_t + t looking at the textured plane of frame t.

    Rendered at SUPERSAMPLE x the size with the intrinsics resized accordingly, then area-averaged."""
    h, w = size
    f = SUPERSAMPLE
    K = resize_intrinsics(K, (h, w), (h * f, w * f))
    h, w = h * f, w * f
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T
    n_c = R @ normal
    h_c = height - normal @ R.T @ t
    denom = rays @ n_c
    with np.errstate(divide="ignore", invalid="ignore"):
        z = -h_c / denom
    hit = np.isfinite(z) & (z > 0)
    P_c = rays * np.where(hit, z, 0)[..., None]
    P_t = (P_c - t) @ R  # R^T (P_c - t), row vectors
    X, Z = P_t[..., 0], P_t[..., 2]
    on_road = hit & (np.abs(X) < ROAD_HALF_WIDTH_M) & (Z > 0.5) & (Z < ROAD_MAX_DEPTH_M)
    map_x = ((X + TEXTURE_HALF_M) * TEXELS_PER_M).astype(np.float32)
    map_y = (Z * TEXELS_PER_M).astype(np.float32)
    road = cv2.remap(tex, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    grass = 0.35 + 0.1 * np.sin(X * 3.0) * np.cos(Z * 2.0)
    sky = np.full((h, w), 0.8, np.float32)
    gray = np.where(on_road, road, np.where(hit & (Z < TEXTURE_DEPTH_M), grass, sky)).astype(np.float32)
    gray = cv2.resize(gray, (w // f, h // f), interpolation=cv2.INTER_AREA)
    on_road = cv2.resize(on_road.astype(np.float32), (w // f, h // f), interpolation=cv2.INTER_AREA) > 0.5
    gray = gray + rng.normal(0, 0.004, gray.shape).astype(np.float32)
    img = np.clip(np.stack([gray, gray * 0.98, gray * 0.95], -1) * 255 + 0.5, 0, 255).astype(np.uint8)
    return img, on_road


def make_road_pair(width: int = 640, height: int = 192, forward_m: float = 1.0, yaw_deg: float = 1.0,
                   pitch_deg: float = 0.5, seed: int = 0) -> RoadPair:
    """Frame t at the origin, frame s one step behind it (s = t - 1): camera s sits `forward_m` behind and
    turned by yaw/pitch, so T_{t->s} moves points of t forward by `forward_m` in s. KITTI-like K."""
    rng = np.random.default_rng(seed)
    tex = _texture(rng)
    K = kitti_like_intrinsics(width, height)
    normal = np.array([0.0, -1.0, 0.0])
    ya, pa = np.radians(yaw_deg), np.radians(pitch_deg)
    Ry = np.array([[np.cos(ya), 0, np.sin(ya)], [0, 1, 0], [-np.sin(ya), 0, np.cos(ya)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(pa), -np.sin(pa)], [0, np.sin(pa), np.cos(pa)]])
    R = Ry @ Rx
    t = np.array([0.05, 0.0, forward_m])
    s_T_t = np.eye(4)
    s_T_t[:3, :3], s_T_t[:3, 3] = R, t
    img_t, mask_t = _render(tex, K, (height, width), np.eye(3), np.zeros(3), normal, CAMERA_HEIGHT_M, rng)
    img_s, mask_s = _render(tex, K, (height, width), R, t, normal, CAMERA_HEIGHT_M, rng)
    H = plane_homography(torch.as_tensor(K)[None], torch.as_tensor(s_T_t)[None], torch.as_tensor(normal)[None],
                         torch.tensor([CAMERA_HEIGHT_M], dtype=torch.float64))[0].numpy()
    return RoadPair(img_t, img_s, mask_t, mask_s, K, s_T_t, normal, CAMERA_HEIGHT_M, H / H[2, 2])
