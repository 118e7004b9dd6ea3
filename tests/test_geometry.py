"""Specifications of roadsfm.geometry: the homography layer, its derivatives, intrinsics and poses."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from kornia.geometry.conversions import axis_angle_to_rotation_matrix

from roadsfm.geometry import (
    flip_intrinsics,
    ground_plane_from_residuals,
    invert_intrinsics,
    invert_transform,
    kitti_like_intrinsics,
    make_transform,
    plane_depth,
    plane_homography,
    pose_vec_to_transform,
    relative_transform,
    resize_intrinsics,
    sample_image,
    tilt_normals,
    warp_by_depth,
    warp_by_homography,
)
from roadsfm.evaluation.ground import normal_tilts_deg
from roadsfm.geometry.warp import project

DT = torch.float64


def _random_cameras(g: torch.Generator, batch: int) -> torch.Tensor:
    """Intrinsics (B, 3, 3): focal lengths 50-250 px, principal points anywhere in a 128 x 64 image, small skew."""
    K = torch.zeros(batch, 3, 3, dtype=DT)
    K[:, 0, 0] = 50 + 200 * torch.rand(batch, generator=g, dtype=DT)
    K[:, 1, 1] = 50 + 200 * torch.rand(batch, generator=g, dtype=DT)
    K[:, 0, 1] = 0.5 * torch.randn(batch, generator=g, dtype=DT)
    K[:, 0, 2] = 128 * torch.rand(batch, generator=g, dtype=DT)
    K[:, 1, 2] = 64 * torch.rand(batch, generator=g, dtype=DT)
    K[:, 2, 2] = 1
    return K


def _random_poses(g: torch.Generator, batch: int) -> torch.Tensor:
    """T_{t->s} (B, 4, 4): rotations up to about 0.2 rad, translations up to about 1 m."""
    R = axis_angle_to_rotation_matrix(0.1 * torch.randn(batch, 3, generator=g, dtype=DT))
    return make_transform(R, 0.5 * torch.randn(batch, 3, generator=g, dtype=DT))


def _random_planes(g: torch.Generator, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit normals (B, 3) within about 20 degrees of up (-y) and heights (B,) of 1-3 m."""
    normal = F.normalize(torch.tensor([0.0, -1.0, 0.0], dtype=DT) + 0.3 * torch.randn(batch, 3, generator=g, dtype=DT), dim=-1)
    return normal, 1 + 2 * torch.rand(batch, generator=g, dtype=DT)


def _dehomogenise(x: torch.Tensor) -> torch.Tensor:
    return x[..., :2] / x[..., 2:]


# --- the homography layer -----------------------------------------------------------------


def test_plane_homography_maps_projections_of_plane_points_between_views():
    g = torch.Generator().manual_seed(0)
    batch, n = 32, 200
    K, s_T_t = _random_cameras(g, batch), _random_poses(g, batch)
    normal, height = _random_planes(g, batch)
    # Points of the plane N^T P + h = 0 seen through random pixels of view t (rays below the horizon).
    uv = torch.rand(batch, n, 2, generator=g, dtype=DT) * torch.tensor([128.0, 64.0], dtype=DT)
    pixels = torch.cat([uv, torch.ones(batch, n, 1, dtype=DT)], dim=-1)
    rays = pixels @ torch.linalg.inv(K).transpose(1, 2)
    z = -height[:, None] / (rays @ normal[:, :, None])[..., 0]
    points_t = rays * z[..., None]
    points_s = points_t @ s_T_t[:, :3, :3].transpose(1, 2) + s_T_t[:, None, :3, 3]
    ok = (z > 0.5) & (z < 100) & (points_s[..., 2] > 0.5)
    assert ok.float().mean() > 0.3  # enough visible plane points for the test to mean something
    expected = _dehomogenise(points_s @ K.transpose(1, 2))
    mapped = _dehomogenise(pixels @ plane_homography(K, s_T_t, normal, height).transpose(1, 2))
    error = (mapped - expected).norm(dim=-1)[ok]
    assert error.max() < 1e-3


def test_plane_homography_warp_equals_depth_warp_with_plane_depth_on_plane_pixels():
    g = torch.Generator().manual_seed(1)
    batch, h, w = 4, 64, 128
    K = torch.as_tensor(kitti_like_intrinsics(w, h), dtype=DT).expand(batch, 3, 3).clone()
    R = axis_angle_to_rotation_matrix(0.02 * torch.randn(batch, 3, generator=g, dtype=DT))
    s_T_t = make_transform(R, torch.tensor([0.0, 0.0, -1.0], dtype=DT) + 0.1 * torch.randn(batch, 3, generator=g, dtype=DT))
    normal, height = _random_planes(g, batch)
    normal = F.normalize(normal + torch.tensor([0.0, -3.0, 0.0], dtype=DT), dim=-1)  # keep the plane road-like
    source = F.interpolate(torch.rand(batch, 3, 16, 32, generator=g, dtype=DT), size=(h, w), mode="bilinear", align_corners=False)
    depth = plane_depth(invert_intrinsics(K), normal, height, (h, w))
    on_plane = torch.isfinite(depth) & (depth < 80)
    finite_depth = torch.where(on_plane, depth, torch.ones_like(depth))
    by_depth, valid_depth = warp_by_depth(source, finite_depth, K, invert_intrinsics(K), s_T_t)
    by_homography, valid_homography = warp_by_homography(source, plane_homography(K, s_T_t, normal, height))
    both = on_plane & (valid_depth > 0) & (valid_homography > 0)
    assert both.float().mean() > 0.3
    assert (by_depth - by_homography).abs().amax(dim=1, keepdim=True)[both].max() < 1e-6
    assert torch.equal(valid_depth.bool() & on_plane, valid_homography.bool() & on_plane)


def test_plane_homography_passes_gradcheck_in_float64():
    g = torch.Generator().manual_seed(2)
    K, s_T_t = _random_cameras(g, 2), _random_poses(g, 2)
    normal, height = _random_planes(g, 2)
    inputs = tuple(x.clone().requires_grad_(True) for x in (K, s_T_t, normal, height))
    assert torch.autograd.gradcheck(plane_homography, inputs, eps=1e-6, atol=1e-6)


@pytest.fixture
def homography_inputs():
    """One camera, motion, plane and a pixel x, all float64."""
    g = torch.Generator().manual_seed(3)
    K, s_T_t = _random_cameras(g, 1), _random_poses(g, 1)
    normal, height = _random_planes(g, 1)
    x = torch.tensor([40.0, 50.0, 1.0], dtype=DT)
    return K[0], s_T_t[0, :3, :3], s_T_t[0, :3, 3], normal[0], height[0], x


def _jacobian(f, x):
    return torch.autograd.functional.jacobian(f, x)


def test_euclidean_homography_derivatives_match_the_papers(homography_inputs):
    """y = (R - t N^T / h) x: dy/dt = -(N^T x / h) I, dy/dN = -t x^T / h, dy/dh = t N^T x / h^2, dy/dw = -(R x)^."""
    _, R, t, N, h, x = homography_inputs
    y = lambda R_, t_, N_, h_: (R_ - torch.outer(t_, N_) / h_) @ x
    assert torch.allclose(_jacobian(lambda v: y(R, v, N, h), t), -(N @ x) / h * torch.eye(3, dtype=DT))
    assert torch.allclose(_jacobian(lambda v: y(R, t, v, h), N), -torch.outer(t, x) / h)
    assert torch.allclose(_jacobian(lambda v: y(R, t, N, v), h), t * (N @ x) / h**2)
    # rotation perturbed on the left, R(w) = exp(w^) R: d(Hx)/dw at w = 0 is -(R x)^ (the paper's first formula)
    Rx = R @ x
    skew = torch.tensor([[0, -Rx[2], Rx[1]], [Rx[2], 0, -Rx[0]], [-Rx[1], Rx[0], 0]], dtype=DT)
    rotated = lambda w: y(axis_angle_to_rotation_matrix(w[None])[0] @ R, t, N, h)
    assert torch.allclose(_jacobian(rotated, torch.zeros(3, dtype=DT)), -skew)


def test_plane_homography_autograd_derivatives_match_the_papers_in_pixels(homography_inputs):
    """With H = K (R - t N^T / h) K^-1 and a pixel x: d(Hx)/dh = K t N^T K^-1 x / h^2 and likewise for t, N."""
    K, R, t, N, h, x = homography_inputs
    T = make_transform(R[None], t[None])
    inv_K = torch.linalg.inv(K)
    Hx_of_h = lambda v: plane_homography(K[None], T, N[None], v.reshape(1))[0] @ x
    Hx_of_t = lambda v: plane_homography(K[None], make_transform(R[None], v[None]), N[None], h.reshape(1))[0] @ x
    Hx_of_N = lambda v: plane_homography(K[None], T, v[None], h.reshape(1))[0] @ x
    ray = inv_K @ x
    assert torch.allclose(_jacobian(Hx_of_h, h), K @ t * (N @ ray) / h**2)
    assert torch.allclose(_jacobian(Hx_of_t, t), -(N @ ray) / h * K)
    assert torch.allclose(_jacobian(Hx_of_N, N), -torch.outer(K @ t, ray) / h)


def test_plane_homography_is_the_identity_without_motion():
    g = torch.Generator().manual_seed(4)
    K = _random_cameras(g, 3)
    normal, height = _random_planes(g, 3)
    H = plane_homography(K, torch.eye(4, dtype=DT).expand(3, 4, 4), normal, height)
    assert torch.allclose(H, torch.eye(3, dtype=DT).expand(3, 3, 3))


def test_plane_homography_names_a_misshapen_height():
    with pytest.raises(ValueError, match="height"):
        plane_homography(torch.eye(3)[None], torch.eye(4)[None], torch.tensor([[0.0, -1.0, 0.0]]), torch.tensor(1.5))


# --- intrinsics ---------------------------------------------------------------------------


def _ramp(h: int, w: int) -> torch.Tensor:
    """An image (1, 1, h, w) whose value at pixel (u, v) is 3 u + 7 v: bilinear resampling reproduces it exactly."""
    v, u = torch.meshgrid(torch.arange(h, dtype=DT), torch.arange(w, dtype=DT), indexing="ij")
    return (3 * u + 7 * v)[None, None]


@pytest.mark.parametrize("dst_size", [(32, 64), (96, 160), (48, 200)])
def test_resized_intrinsics_project_a_point_onto_the_same_image_content(dst_size):
    src_size = (64, 128)
    K = torch.as_tensor(kitti_like_intrinsics(src_size[1], src_size[0]), dtype=DT)[None]
    image = _ramp(*src_size)
    # (the points project far from the borders, where the resize clamps and the ramp would bend)
    resized = F.interpolate(image, size=dst_size, mode="bilinear", align_corners=False, antialias=False)
    K_resized = resize_intrinsics(K, src_size, dst_size)
    points = torch.tensor([[1.0, 0.5, 6.0], [-2.0, -0.4, 9.0], [0.3, 0.2, 4.0]], dtype=DT).T.reshape(1, 3, 3, 1)
    pix, _ = project(points, K)
    pix_resized, _ = project(points, K_resized)
    content, _ = sample_image(image, pix)
    content_resized, _ = sample_image(resized, pix_resized)
    assert torch.allclose(content_resized, content, atol=1e-9)
    # the check can fail: scaling cx by W/W0 alone (no half-pixel shift) misses by a visible amount
    naive = K.clone()
    naive[:, 0] *= dst_size[1] / src_size[1]
    naive[:, 1] *= dst_size[0] / src_size[0]
    content_naive, _ = sample_image(resized, project(points, naive)[0])
    assert (content_naive - content).abs().max() > 0.5


def test_resize_intrinsics_round_trips():
    K = kitti_like_intrinsics(1242, 375)
    back = resize_intrinsics(resize_intrinsics(K, (375, 1242), (192, 640)), (192, 640), (375, 1242))
    assert np.allclose(back, K)


def test_flipped_intrinsics_project_the_mirrored_point_onto_the_flipped_pixel():
    h, w = 64, 128
    K = torch.as_tensor(kitti_like_intrinsics(w, h), dtype=DT)[None]
    K[:, 0, 2] += 3.7  # principal point off centre, so the flip is not trivially symmetric
    image = _ramp(h, w)
    flipped = torch.flip(image, dims=[-1])
    points = torch.tensor([[1.0, 0.5, 6.0], [-2.0, -0.4, 9.0]], dtype=DT).T.reshape(1, 3, 2, 1)
    mirrored = points * torch.tensor([-1.0, 1.0, 1.0], dtype=DT).view(1, 3, 1, 1)
    pix, _ = project(points, K)
    pix_flipped, _ = project(mirrored, flip_intrinsics(K, w))
    assert torch.allclose(pix_flipped[..., 0], (w - 1) - pix[..., 0])
    assert torch.allclose(pix_flipped[..., 1], pix[..., 1])
    assert torch.allclose(sample_image(flipped, pix_flipped)[0], sample_image(image, pix)[0], atol=1e-9)


def test_flip_intrinsics_twice_is_the_identity():
    K = kitti_like_intrinsics(128, 64)
    K[0, 2] = 50.0
    assert np.allclose(flip_intrinsics(flip_intrinsics(K, 128), 128), K)


# --- poses --------------------------------------------------------------------------------


def test_pose_vec_to_transform_with_invert_gives_the_inverse():
    g = torch.Generator().manual_seed(5)
    axis_angle, translation = 0.3 * torch.randn(8, 3, generator=g, dtype=DT), torch.randn(8, 3, generator=g, dtype=DT)
    T = pose_vec_to_transform(axis_angle, translation)
    T_inv = pose_vec_to_transform(axis_angle, translation, invert=True)
    assert torch.allclose(T_inv @ T, torch.eye(4, dtype=DT).expand(8, 4, 4))
    assert torch.allclose(T[:, :3, 3], translation)  # [R | t]: the translation is applied after the rotation


def test_invert_transform_matches_the_matrix_inverse():
    T = _random_poses(torch.Generator().manual_seed(6), 5)
    assert torch.allclose(invert_transform(T), torch.linalg.inv(T))


@pytest.mark.parametrize("backend", ["torch", "numpy"])
def test_relative_transform_maps_points_of_frame_t_into_frame_s(backend):
    g = torch.Generator().manual_seed(7)
    world_T_t, world_T_s = _random_poses(g, 4), _random_poses(g, 4)
    X = torch.cat([torch.randn(4, 3, 1, generator=g, dtype=DT), torch.ones(4, 1, 1, dtype=DT)], 1)  # world points
    P_t, P_s = torch.linalg.solve(world_T_t, X), torch.linalg.solve(world_T_s, X)
    if backend == "torch":
        s_T_t = relative_transform(world_T_t, world_T_s)
    else:
        s_T_t = torch.as_tensor(relative_transform(world_T_t.numpy(), world_T_s.numpy()))
    assert torch.allclose(s_T_t @ P_t, P_s)


# --- ground plane -------------------------------------------------------------------------


def test_pure_pitch_turns_the_normal_within_the_y_z_plane_and_keeps_it_unit():
    pitch = torch.tensor([-0.1, -0.02, 0.035, 0.2], dtype=DT)
    residuals = torch.stack([pitch, torch.zeros_like(pitch), torch.zeros_like(pitch)], dim=-1)
    normal, height = ground_plane_from_residuals(residuals, torch.tensor([0.0, -1.0, 0.0], dtype=DT), 1.65)
    assert torch.allclose(normal[:, 0], torch.zeros(4, dtype=DT))
    assert torch.allclose(normal.norm(dim=-1), torch.ones(4, dtype=DT))
    assert torch.allclose(torch.arccos(-normal[:, 1]), pitch.abs())  # turned by exactly the pitch
    assert torch.allclose(height, torch.full((4,), 1.65, dtype=DT))


def test_pure_roll_turns_the_normal_within_the_x_y_plane():
    residuals = torch.tensor([[0.0, 0.05, 0.0]], dtype=DT)
    normal, _ = ground_plane_from_residuals(residuals, torch.tensor([0.0, -1.0, 0.0], dtype=DT), 1.65)
    assert abs(float(normal[0, 2])) < 1e-12 and torch.isclose(torch.arccos(-normal[0, 1]), torch.tensor(0.05, dtype=DT))


def test_height_residual_adds_to_the_prior_height():
    residuals = torch.tensor([[0.01, -0.02, 0.07], [0.0, 0.0, -0.1]], dtype=DT)
    _, height = ground_plane_from_residuals(residuals, torch.tensor([0.0, -1.0, 0.0], dtype=DT), 1.65)
    assert torch.allclose(height, torch.tensor([1.72, 1.55], dtype=DT))


def test_ground_plane_keeps_a_tilted_prior_unit_under_pitch_and_roll():
    prior = F.normalize(torch.tensor([0.05, -1.0, 0.08], dtype=DT), dim=0)
    residuals = torch.tensor([[0.03, -0.02, 0.0]], dtype=DT)
    normal, _ = ground_plane_from_residuals(residuals, prior, 1.65)
    assert torch.isclose(normal.norm(), torch.tensor(1.0, dtype=DT))
    assert not torch.allclose(normal[0], prior)


def test_ground_plane_names_misshapen_residuals():
    with pytest.raises(ValueError, match="residuals"):
        ground_plane_from_residuals(torch.zeros(3), torch.tensor([0.0, -1.0, 0.0]), 1.65)


def test_tilt_normals_pitch_offset_raises_the_pitch_by_the_offset_and_keeps_a_unit_normal():
    normal = torch.tensor([[0.0, -math.cos(0.01), math.sin(0.01)]])
    turned = tilt_normals(normal, 1.5)
    before, after = normal_tilts_deg(normal.numpy())[0][0], normal_tilts_deg(turned.numpy())[0][0]
    assert after - before == pytest.approx(1.5, abs=1e-5)
    assert turned.norm().item() == pytest.approx(1.0, abs=1e-6)


def test_tilt_normals_roll_offset_raises_the_roll_and_leaves_the_pitch():
    normal = torch.tensor([[0.0, -math.cos(0.01), math.sin(0.01)], [0.0, -1.0, 0.0]])
    turned = tilt_normals(normal, -0.8, "roll")
    (p0, r0), (p1, r1) = normal_tilts_deg(normal.numpy()), normal_tilts_deg(turned.numpy())
    assert r1 - r0 == pytest.approx([-0.8, -0.8], abs=1e-5)
    assert p1[1] == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="tilt must be one of"):
        tilt_normals(normal, 1.0, "yaw")
