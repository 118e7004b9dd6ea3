"""Specifications of roadsfm.losses: photometric, smoothness, road homography, lateral motion prior and scale step."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
from kornia.geometry.conversions import axis_angle_to_rotation_matrix
from train_helpers import compose_config, tiny_overrides

from roadsfm.bench import make_batch
from roadsfm.geometry import (
    backproject,
    ground_plane_from_residuals,
    invert_intrinsics,
    kitti_like_intrinsics,
    make_transform,
    plane_depth,
    plane_homography,
    resize_intrinsics,
    warp_by_depth,
)
from roadsfm.losses import (
    IDENTITY_TIE_BREAK,
    apply_scale,
    homography_loss,
    identity_error,
    lateral_motion_loss,
    lateral_residual,
    photometric_error,
    reprojection_loss,
    smoothness_loss,
    ssim_map,
)
from roadsfm.module import LossSettings
from roadsfm.training import build_model

H, W = 64, 128
SUPERSAMPLE = 4  # render at 4x and average: pixel values are pixel-area means, as a camera's are


def _texture(points: torch.Tensor, axes: torch.Tensor) -> torch.Tensor:
    """A smooth colour texture (B, 3, h, w) of 3D points (B, 3, h, w), fixed to the plane spanned by `axes` (2, 3).

    Wavelengths 0.3 to 1.3 m: detailed enough for SSIM and L1, smooth enough for bilinear warps at 64x128.
    """
    a = torch.einsum("kc,bchw->bkhw", axes.to(points.dtype), points)
    u, v = a[:, 0], a[:, 1]
    channels = [
        0.5
        + 0.25 * torch.sin(2 * math.pi * u / 0.9) * torch.cos(2 * math.pi * v / 1.3)
        + 0.2 * torch.sin(2 * math.pi * (u + v) / 0.45),
        0.5 + 0.3 * torch.sin(2 * math.pi * (0.6 * u - v) / 0.7 + 1.0) + 0.15 * torch.cos(2 * math.pi * v / 0.3),
        0.5 + 0.3 * torch.cos(2 * math.pi * (u + 0.3 * v) / 1.1) * torch.sin(2 * math.pi * v / 0.6 + 0.5),
    ]
    return torch.stack(channels, dim=1).clamp(0, 1)


def render_plane(K, world_T_cam, normal, height, axes, size=(H, W), sky=0.3):
    """Image (B, 3, h, w) of the textured plane N^T P + h = 0 (world = camera frame t), seen by cameras world_T_cam.

    Rendered at SUPERSAMPLE x with the resized intrinsics and area-averaged, so pixel centres
    follow the project's convention. Rays that miss the plane see a flat grey `sky`.
    """
    h, w = size
    big = (h * SUPERSAMPLE, w * SUPERSAMPLE)
    K_big = resize_intrinsics(K, size, big)
    cam_T_world = torch.linalg.inv(world_T_cam)
    # The plane in the camera's frame: N_c = R N, h_c = h - N_c^T t (R, t of cam_T_world).
    R, t = cam_T_world[:, :3, :3], cam_T_world[:, :3, 3]
    n_cam = (R @ normal.unsqueeze(-1)).squeeze(-1)
    h_cam = height - (n_cam * t).sum(-1)
    depth = plane_depth(invert_intrinsics(K_big), n_cam, h_cam, big)
    hit = torch.isfinite(depth) & (depth < 200)
    points_cam = backproject(torch.where(hit, depth, torch.ones_like(depth)), invert_intrinsics(K_big))
    b = points_cam.shape[0]
    flat = points_cam.reshape(b, 3, -1)
    points_world = (world_T_cam[:, :3, :3] @ flat + world_T_cam[:, :3, 3:]).reshape_as(points_cam)
    image = torch.where(hit, _texture(points_world, axes), torch.full_like(points_world, sky))
    return F.avg_pool2d(image, SUPERSAMPLE)


def _camera(batch=1, dtype=torch.float64):
    return torch.as_tensor(kitti_like_intrinsics(W, H), dtype=dtype).expand(batch, 3, 3).clone()


def _pose(angles=(0.0, 0.0, 0.0), translation=(0.0, 0.0, 0.0), dtype=torch.float64):
    R = axis_angle_to_rotation_matrix(torch.tensor([angles], dtype=dtype))
    return make_transform(R, torch.tensor([translation], dtype=dtype))


# A wall 4 m ahead, tilted so depth varies over the image (normal towards the camera, h > 0).
WALL_NORMAL = F.normalize(torch.tensor([[0.25, -0.15, -1.0]], dtype=torch.float64), dim=-1)
WALL_HEIGHT = torch.tensor([4.0], dtype=torch.float64)
# The road: level, 1.5 m below the camera.
ROAD_NORMAL = torch.tensor([[0.0, -1.0, 0.0]], dtype=torch.float64)
ROAD_HEIGHT = torch.tensor([1.5], dtype=torch.float64)
# Road texture coordinates: stretched 4x across and 20x along the road, so that the texture
# (wavelengths 1.2-5 m across, 6-26 m along) is not aliased by the foreshortened rows up to 12 m.
ROAD_AXES = torch.tensor([[0.25, 0.0, 0.0], [0.0, 0.0, 0.05]], dtype=torch.float64)
ROAD_MASK_DEPTH = 12.0


def _wall_axes():
    n = WALL_NORMAL[0]
    a = F.normalize(torch.linalg.cross(n, torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)), dim=0)
    return torch.stack([a, torch.linalg.cross(n, a)])


@pytest.fixture(scope="module")
def wall_pair():
    """Target and source views of the textured wall; the source camera moved and turned a little."""
    K = _camera()
    world_T_s = _pose((0.01, -0.03, 0.005), (0.3, 0.05, 0.4))
    target = render_plane(K, torch.eye(4, dtype=torch.float64)[None], WALL_NORMAL, WALL_HEIGHT, _wall_axes())
    source = render_plane(K, world_T_s, WALL_NORMAL, WALL_HEIGHT, _wall_axes())
    s_T_t = torch.linalg.inv(world_T_s)  # world = frame t
    depth = plane_depth(invert_intrinsics(K), WALL_NORMAL, WALL_HEIGHT, (H, W))
    return dict(K=K, target=target.float(), source=source.float(), s_T_t=s_T_t, depth=depth)


def _warp(pair, s_T_t):
    K = pair["K"]
    warped, valid = warp_by_depth(pair["source"].double(), pair["depth"], K, invert_intrinsics(K), s_T_t)
    return warped.float(), valid.float()


def _masked_mean(error, valid):
    return float((error * valid).sum() / valid.sum())


# --- photometric -------------------------------------------------------------------------


def test_photometric_error_is_zero_for_identical_images():
    x = torch.rand(2, 3, 16, 24, generator=torch.Generator().manual_seed(0))
    assert photometric_error(x, x).abs().max() < 1e-6


def test_photometric_error_has_one_channel_per_pixel():
    x, y = torch.rand(2, 3, 16, 24), torch.rand(2, 3, 16, 24)
    assert photometric_error(x, y).shape == (2, 1, 16, 24)


def test_photometric_error_of_correct_warp_of_textured_plane_is_near_zero(wall_pair):
    warped, valid = _warp(wall_pair, wall_pair["s_T_t"])
    assert valid.mean() > 0.7  # most of the target is seen by the source
    assert _masked_mean(photometric_error(warped, wall_pair["target"]), valid) < 0.01


def test_photometric_error_of_wrong_pose_is_clearly_larger(wall_pair):
    good, valid_good = _warp(wall_pair, wall_pair["s_T_t"])
    wrong_pose = wall_pair["s_T_t"].clone()
    wrong_pose[:, 0, 3] += 0.15  # 15 cm sideways
    bad, valid_bad = _warp(wall_pair, wrong_pose)
    valid = valid_good * valid_bad
    err_good = _masked_mean(photometric_error(good, wall_pair["target"]), valid)
    err_bad = _masked_mean(photometric_error(bad, wall_pair["target"]), valid)
    assert err_bad > 5 * err_good
    assert err_bad > 0.05


@pytest.mark.parametrize("size", [(16, 24), (5, 7)])
def test_ssim_map_equals_kornias_ssim_with_a_3x3_window(size):
    from kornia.metrics import ssim

    g = torch.Generator().manual_seed(2)
    x, y = torch.rand(2, 3, *size, generator=g), torch.rand(2, 3, *size, generator=g)
    assert torch.allclose(ssim_map(x, y), ssim(x, y, 3, padding="same"), atol=1e-5)


def test_photometric_error_runs_in_float32_under_bf16_autocast():
    g = torch.Generator().manual_seed(3)
    x, y = torch.rand(1, 3, 16, 24, generator=g), torch.rand(1, 3, 16, 24, generator=g)
    reference = photometric_error(x, y)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = photometric_error(x, y)
    assert out.dtype == torch.float32 and torch.allclose(out, reference, atol=1e-6)


def _monodepth2_style_ssim(x, y):
    """Reference SSIM with a uniform 3x3 window over reflection padding (Monodepth2's definition)."""
    pool = lambda z: F.avg_pool2d(F.pad(z, (1, 1, 1, 1), mode="reflect"), 3, 1)
    mu_x, mu_y = pool(x), pool(y)
    sxx, syy, sxy = pool(x * x) - mu_x**2, pool(y * y) - mu_y**2, pool(x * y) - mu_x * mu_y
    c1, c2 = 0.01**2, 0.03**2
    return ((2 * mu_x * mu_y + c1) * (2 * sxy + c2)) / ((mu_x**2 + mu_y**2 + c1) * (sxx + syy + c2))


def test_photometric_error_stays_within_five_percent_of_monodepth2s_uniform_window_ssim(wall_pair):
    wrong_pose = wall_pair["s_T_t"].clone()
    wrong_pose[:, 0, 3] += 0.05
    warped, valid = _warp(wall_pair, wrong_pose)
    target = wall_pair["target"]
    ours = photometric_error(warped, target)
    dssim = ((1 - _monodepth2_style_ssim(warped, target)) / 2).clamp(0, 1)
    reference = (0.85 * dssim + 0.15 * (warped - target).abs()).mean(1, keepdim=True)
    relative = abs(_masked_mean(ours, valid) - _masked_mean(reference, valid)) / _masked_mean(reference, valid)
    assert relative < 0.05
    # and the two rank pixels nearly alike
    a, b = ours[valid > 0], reference[valid > 0]
    assert torch.corrcoef(torch.stack([a, b]))[0, 1] > 0.97


def _two_halves():
    g = torch.Generator().manual_seed(1)
    texture = F.interpolate(torch.rand(1, 3, 16, 32, generator=g), size=(32, 64), mode="bilinear", align_corners=False)
    other = F.interpolate(torch.rand(1, 3, 16, 32, generator=g), size=(32, 64), mode="bilinear", align_corners=False)
    return texture, other


def test_automask_excludes_static_pixels_where_the_unwarped_source_already_matches():
    target, other = _two_halves()
    left = torch.zeros(1, 1, 32, 64, dtype=torch.bool)
    left[..., :32] = True
    # Left half static (source equals target, the warp is wrong there); right half moved (warp exact).
    source = torch.where(left, target, other)
    warped = torch.where(left, torch.roll(target, 5, dims=-1), target)
    torch.manual_seed(0)
    _, info = reprojection_loss(target, warped[:, None], source[:, None], automask=True)
    mask = info["automask"][0, 0]
    assert not mask[:, 2:30].any()  # static: excluded (away from the seam, where SSIM's window mixes halves)
    assert mask[:, 34:].all()  # moved and well warped: kept


def test_automask_zeroes_the_loss_of_a_fully_static_pair_with_a_wrong_warp():
    target, _ = _two_halves()
    warped = torch.roll(target, 5, dims=-1)
    torch.manual_seed(0)
    masked, _ = reprojection_loss(target, warped[:, None], target[:, None], automask=True)
    unmasked, _ = reprojection_loss(target, warped[:, None], target[:, None], automask=False)
    assert masked < 10 * IDENTITY_TIE_BREAK
    assert unmasked > 0.05


def test_reprojection_loss_takes_the_per_pixel_minimum_over_sources():
    target, other = _two_halves()
    left = torch.zeros(1, 1, 32, 64, dtype=torch.bool)
    left[..., :32] = True
    good_left = torch.where(left, target, other)  # source 1 explains the left half
    good_right = torch.where(left, other, target)  # source 2 the right half
    warped = torch.stack([good_left, good_right], dim=1)
    both, info = reprojection_loss(target, warped, automask=False)
    only_first, _ = reprojection_loss(target, warped[:, :1], automask=False)
    only_second, _ = reprojection_loss(target, warped[:, 1:], automask=False)
    assert both < 0.01  # only the seam's SSIM window sees the wrong half
    assert only_first > 10 * both and only_second > 10 * both
    assert info["min_error"].shape == (1, 1, 32, 64)


def test_reprojection_loss_ignores_invalid_warped_pixels_in_the_minimum():
    target, other = _two_halves()
    warped = torch.stack([other, target], dim=1)  # source 2 would be perfect ...
    valid = torch.tensor([True, False]).view(1, 2, 1, 1, 1).expand(1, 2, 1, 32, 64)  # ... but it is invalid
    loss, _ = reprojection_loss(target, warped, automask=False, valid=valid)
    reference, _ = reprojection_loss(target, warped[:, :1], automask=False)
    assert torch.isclose(loss, reference)


def test_reprojection_loss_leaves_pixels_without_a_valid_warp_out_of_the_mean():
    target, other = _two_halves()
    valid = torch.ones(1, 1, 1, 32, 64, dtype=torch.bool)
    valid[..., 32:] = False
    warped = torch.where(valid[:, 0], other, torch.full_like(other, 9.0))  # garbage where invalid
    loss, info = reprojection_loss(target, warped[:, None], automask=False, valid=valid)
    expected = photometric_error(warped, target)[..., :32].mean()
    assert torch.isclose(loss, expected, rtol=1e-5)
    assert info["used"].float().mean() == 0.5


def test_identity_tie_breaker_is_reproducible_under_torchs_seed_and_tiny():
    target, other = _two_halves()
    torch.manual_seed(3)
    a = identity_error(target, other[:, None])
    torch.manual_seed(3)
    b = identity_error(target, other[:, None])
    clean = photometric_error(other, target)[:, 0]
    assert torch.equal(a, b)
    assert (a[:, 0] - clean).abs().max() < 10 * IDENTITY_TIE_BREAK
    assert (a[:, 0] - clean).abs().max() > 0


def test_precomputed_identity_error_gives_the_same_loss():
    target, other = _two_halves()
    warped = torch.roll(target, 2, dims=-1)[:, None]
    torch.manual_seed(5)
    direct, _ = reprojection_loss(target, warped, other[:, None])
    torch.manual_seed(5)
    identity = identity_error(target, other[:, None])
    reused, _ = reprojection_loss(target, warped, identity=identity)
    assert torch.equal(direct, reused)


def test_reprojection_loss_uses_the_error_function_it_is_given():
    target, other = _two_halves()
    l1 = lambda pred, tgt, alpha: (pred - tgt).abs().mean(1, keepdim=True)
    loss, _ = reprojection_loss(target, other[:, None], automask=False, error_fn=l1)
    assert torch.isclose(loss, (other - target).abs().mean())


def test_reprojection_loss_backpropagates_into_the_warped_images():
    target, other = _two_halves()
    warped = other[:, None].clone().requires_grad_(True)
    loss, _ = reprojection_loss(target, warped, automask=False)
    loss.backward()
    assert warped.grad.abs().sum() > 0


def test_reprojection_loss_names_a_misshapen_argument():
    with pytest.raises(ValueError, match="warped"):
        reprojection_loss(torch.rand(1, 3, 8, 8), torch.rand(1, 3, 8, 8))
    with pytest.raises(ValueError, match="sources"):
        reprojection_loss(torch.rand(1, 3, 8, 8), torch.rand(1, 2, 3, 8, 8), torch.rand(1, 3, 3, 8, 8))


# --- smoothness ---------------------------------------------------------------------------


def test_smoothness_is_zero_for_constant_disparity():
    image = torch.rand(2, 3, 16, 32)
    assert smoothness_loss(torch.full((2, 1, 16, 32), 0.3), image) == 0


def test_smoothness_is_higher_for_noisy_than_for_smooth_disparity():
    image = torch.full((1, 3, 16, 32), 0.5)
    ramp = torch.linspace(0.2, 0.4, 32).expand(1, 1, 16, 32)
    noisy = ramp + 0.05 * torch.rand(1, 1, 16, 32, generator=torch.Generator().manual_seed(0))
    assert smoothness_loss(noisy, image) > 3 * smoothness_loss(ramp, image)


def test_smoothness_penalises_a_depth_edge_less_where_the_image_has_an_edge_too():
    disp = torch.full((1, 1, 16, 32), 0.2)
    disp[..., 16:] = 0.6
    flat = torch.full((1, 3, 16, 32), 0.5)
    edge = flat.clone()
    edge[..., 16:] = 1.0  # image edge at the same column
    assert smoothness_loss(disp, edge) < 0.7 * smoothness_loss(disp, flat)


def test_smoothness_does_not_depend_on_the_scale_of_disparity():
    disp = torch.rand(2, 1, 16, 32) + 0.1
    image = torch.rand(2, 3, 16, 32)
    assert torch.isclose(smoothness_loss(disp, image), smoothness_loss(7.0 * disp, image), rtol=1e-4)


def test_smoothness_names_a_misshapen_image():
    with pytest.raises(ValueError, match="image"):
        smoothness_loss(torch.rand(1, 1, 8, 8), torch.rand(1, 3, 4, 4))


# --- road homography ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def road_pair():
    """Target and previous (source) frame of a textured road; the car drove 1 m and pitched 1 degree."""
    K = _camera()
    world_T_s = _pose((0.0175, 0.01, 0.0), (0.05, 0.0, -1.0))
    eye = torch.eye(4, dtype=torch.float64)[None]
    target = render_plane(K, eye, ROAD_NORMAL, ROAD_HEIGHT, ROAD_AXES)
    source = render_plane(K, world_T_s, ROAD_NORMAL, ROAD_HEIGHT, ROAD_AXES)
    depth = plane_depth(invert_intrinsics(K), ROAD_NORMAL, ROAD_HEIGHT, (H, W))
    road_mask = (depth < ROAD_MASK_DEPTH).float()  # near road: far away the texture aliases
    return dict(K=K, target=target.float(), source=source.float(), s_T_t=torch.linalg.inv(world_T_s), road_mask=road_mask.float())


def _road_loss(pair, pitch=0.0, dh=0.0):
    normal, height = ground_plane_from_residuals(
        torch.tensor([[pitch, 0.0, dh]], dtype=torch.float64), ROAD_NORMAL[0], float(ROAD_HEIGHT)
    )
    s_H_t = plane_homography(pair["K"], pair["s_T_t"], normal, height).float()
    return homography_loss(pair["target"], pair["source"], s_H_t, pair["road_mask"])


def test_homography_loss_is_near_zero_for_the_true_plane(road_pair):
    out = _road_loss(road_pair)
    assert out.num_pixels > 0.2 * H * W
    assert out.loss < 0.01


@pytest.mark.parametrize("offsets", [(0.08, 0.04, 0.02, 0.01, 0.0), (-0.08, -0.04, -0.02, -0.01, 0.0)])
def test_homography_loss_falls_monotonically_as_the_pitch_nears_the_truth(road_pair, offsets):
    losses = [float(_road_loss(road_pair, pitch=p).loss) for p in offsets]
    assert all(a > b for a, b in zip(losses, losses[1:])), losses


@pytest.mark.parametrize("offsets", [(0.6, 0.3, 0.15, 0.05, 0.0), (-0.6, -0.3, -0.15, -0.05, 0.0)])
def test_homography_loss_falls_monotonically_as_the_height_nears_the_truth(road_pair, offsets):
    losses = [float(_road_loss(road_pair, dh=d).loss) for d in offsets]
    assert all(a > b for a, b in zip(losses, losses[1:])), losses


def test_homography_loss_gradient_points_the_pitch_towards_the_truth(road_pair):
    residuals = torch.tensor([[0.03, 0.0, 0.0]], dtype=torch.float64, requires_grad=True)
    normal, height = ground_plane_from_residuals(residuals, ROAD_NORMAL[0], float(ROAD_HEIGHT))
    s_H_t = plane_homography(road_pair["K"], road_pair["s_T_t"], normal, height).float()
    homography_loss(road_pair["target"], road_pair["source"], s_H_t, road_pair["road_mask"]).loss.backward()
    assert residuals.grad[0, 0] > 0  # descending lowers the pitch back towards 0


def test_homography_loss_ignores_samples_marked_invalid(road_pair):
    s_H_t = plane_homography(road_pair["K"], road_pair["s_T_t"], ROAD_NORMAL, ROAD_HEIGHT).float()
    garbage = torch.rand_like(road_pair["source"])
    target = torch.cat([road_pair["target"], road_pair["target"]])
    source = torch.cat([road_pair["source"], garbage])
    H2 = torch.cat([s_H_t, s_H_t]).requires_grad_(True)
    mask = torch.cat([road_pair["road_mask"]] * 2)
    out = homography_loss(target, source, H2, mask, sample_valid=torch.tensor([True, False]))
    alone = homography_loss(road_pair["target"], road_pair["source"], s_H_t, road_pair["road_mask"])
    assert torch.isclose(out.loss, alone.loss)
    assert out.num_pixels == alone.num_pixels
    out.loss.backward()
    assert H2.grad[1].abs().max() == 0


def test_homography_loss_without_masked_pixels_is_a_reported_zero_that_carries_gradient(road_pair):
    s_H_t = plane_homography(road_pair["K"], road_pair["s_T_t"], ROAD_NORMAL, ROAD_HEIGHT).float().requires_grad_(True)
    out = homography_loss(road_pair["target"], road_pair["source"], s_H_t, torch.zeros_like(road_pair["road_mask"]))
    assert out.loss == 0 and out.num_pixels == 0
    assert out.loss.requires_grad
    out.loss.backward()
    assert torch.isfinite(s_H_t.grad).all()


def test_homography_loss_unpacks_into_loss_warped_and_weight(road_pair):
    s_H_t = plane_homography(road_pair["K"], road_pair["s_T_t"], ROAD_NORMAL, ROAD_HEIGHT).float()
    loss, warped, weight = homography_loss(road_pair["target"], road_pair["source"], s_H_t, road_pair["road_mask"])
    assert loss.dim() == 0 and warped.shape == (1, 3, H, W) and weight.shape == (1, 1, H, W)
    assert weight.max() <= 1 and (weight <= road_pair["road_mask"]).all()


def test_homography_loss_under_bf16_autocast_matches_float32(road_pair):
    s_H_t = plane_homography(road_pair["K"], road_pair["s_T_t"], ROAD_NORMAL, ROAD_HEIGHT).float()
    args = (road_pair["target"], road_pair["source"], s_H_t, road_pair["road_mask"])
    reference = homography_loss(*args).loss
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = homography_loss(*args).loss
    assert out.dtype == torch.float32 and torch.isclose(out, reference, rtol=1e-5)


def test_homography_loss_names_a_misshapen_road_mask(road_pair):
    with pytest.raises(ValueError, match="road_mask"):
        homography_loss(road_pair["target"], road_pair["source"], torch.eye(3)[None], torch.ones(1, H, W))


# --- scale step ---------------------------------------------------------------------------


def test_height_scale_multiplies_depth_by_calibrated_over_predicted_height():
    depth = torch.rand(2, 1, 4, 6) + 1
    height = torch.tensor([1.5, 2.0])
    scaled = apply_scale(depth, height, 1.65, "height")
    assert torch.allclose(scaled[0], depth[0] * 1.1) and torch.allclose(scaled[1], depth[1] * 0.825)


def test_scale_mode_none_leaves_depth_unchanged():
    depth = torch.rand(2, 1, 4, 6)
    assert torch.equal(apply_scale(depth, torch.tensor([1.0, 3.0]), 1.65, "none"), depth)


def test_height_scale_passes_gradient_to_the_predicted_height():
    height = torch.tensor([1.5], requires_grad=True)
    apply_scale(torch.ones(1, 1, 2, 2), height, 1.65, "height").sum().backward()
    assert torch.isclose(height.grad, torch.tensor([-4 * 1.65 / 1.5**2]))


def test_unknown_scale_mode_is_an_error_naming_the_allowed_modes():
    with pytest.raises(ValueError, match="height.*none"):
        apply_scale(torch.ones(1, 1, 2, 2), torch.ones(1), 1.65, "median")


# ---------------------------------------------------------------- the lateral motion prior (losses/motion.py)
def _arc_pose(psi: float, arc_m: float, slide_m: float = 0.0) -> torch.Tensor:
    """T_{s->t}: a camera that drove `arc_m` metres along a circle, turning by psi (rad) about its y axis,
    then slid `slide_m` sideways (along its own x axis)."""
    radius = arc_m / psi
    c, s = math.cos(psi), math.sin(psi)
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = torch.tensor([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=torch.float64)
    T[:3, 3] = torch.tensor([radius * (1 - c), 0.0, radius * s], dtype=torch.float64) + slide_m * T[:3, 0]
    return T


@pytest.mark.parametrize("psi_deg", [-3.0, 0.7, 5.0])
def test_lateral_residual_is_zero_for_a_car_on_an_arc_in_both_directions(psi_deg):
    T = _arc_pose(math.radians(psi_deg), 1.2)
    assert abs(T[0, 3].item()) > 1e-3  # the chord is not along the heading: t_x alone is not zero
    both = torch.stack([T, torch.linalg.inv(T)])
    assert lateral_residual(both).abs().max().item() < 1e-9


def test_lateral_residual_measures_a_sideways_slide_and_the_loss_trains_the_translation():
    T = torch.stack([_arc_pose(math.radians(2.0), 1.0, slide_m=0.05), _arc_pose(math.radians(-1.0), 0.8)]).float()
    residual = lateral_residual(T)
    assert residual[0].item() == pytest.approx(0.05, abs=1e-3) and abs(residual[1].item()) < 1e-5
    T.requires_grad_(True)
    lateral_motion_loss(T.view(1, 2, 4, 4)).backward()
    assert T.grad[0, 0, 3].item() == pytest.approx(0.5)  # d mean|r| / d t_x of the sliding pose: 1 / 2 poses
    with pytest.raises(ValueError, match="4, 4"):
        lateral_residual(torch.zeros(2, 3, 4))


def test_module_adds_the_weighted_lateral_prior_to_the_total(tiny_world, tmp_path):
    model = build_model(compose_config("train", tiny_overrides(tiny_world) + ["loss.lateral=0.5"], tmp_path))
    batch = make_batch(2, 64, 160)
    with torch.no_grad():
        out = model(batch["image"])
        terms = model.compute_losses(batch, out)
    assert float(terms["lateral"]) == pytest.approx(float(lateral_motion_loss(out["s_T_t"])))
    s = model.loss_settings
    base = s.mu * terms["photometric"] + s.smoothness * terms["smoothness"] + s.xi * terms["homography"]
    base = base + model.road_depth_weight * terms["road_depth"]
    assert float(terms["total"]) == pytest.approx(float(base + 0.5 * terms["lateral"]), rel=1e-6)
    with pytest.raises(ValueError, match="loss.lateral must be"):
        LossSettings.from_mapping({"lateral": -0.1})
