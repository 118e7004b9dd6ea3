"""Ground-normal evaluation: the angle metric, RANSAC planes from depth, and the calibrated KITTI road plane."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from roadsfm.evaluation.ground import (
    fit_plane_ransac,
    ground_normal_errors,
    normal_angle_deg,
    normal_tilts_deg,
    plane_from_calibration,
    plane_from_depth,
)
from roadsfm.geometry import kitti_like_intrinsics, plane_depth

ROAD_CALIB = Path(__file__).parent / "fixtures" / "kitti_road" / "um_000000.txt"


def tilted(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([0.0, -np.cos(a), np.sin(a)])


def test_angle_between_normals_in_degrees():
    assert normal_angle_deg(tilted(2.0), np.array([0.0, -1.0, 0.0]))[0] == pytest.approx(2.0)
    # normals need not be unit length
    assert normal_angle_deg(np.array([[0.0, -3.0, 0.0]]), np.array([[0.0, -1.0, 0.0]]))[0] == pytest.approx(0.0, abs=1e-6)


def test_errors_skip_frames_without_gt():
    gt = np.array([[0.0, -1.0, 0.0], [np.nan] * 3, [0.0, -1.0, 0.0]])
    pred = np.stack([tilted(1.0), tilted(5.0), tilted(3.0)])
    errors = ground_normal_errors(pred, gt)
    assert (errors["mean_deg"], errors["median_deg"], errors["frames"]) == pytest.approx((2.0, 2.0, 2))
    assert errors["pitch"]["bias_deg"] == pytest.approx(2.0)  # frames 0 and 2: pitch 1 and 3 over a level GT


def rolled(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([np.sin(a), -np.cos(a), 0.0])


def test_tilts_of_normals_tilted_forward_and_sideways():
    pitch, roll = normal_tilts_deg(np.stack([tilted(2.0), rolled(-1.5), [0.0, -1.0, 0.0]]))
    assert pitch == pytest.approx([2.0, 0.0, 0.0], abs=1e-9) and roll == pytest.approx([0.0, -1.5, 0.0], abs=1e-9)


def test_errors_tell_a_constant_offset_from_per_frame_tracking():
    rng = np.random.default_rng(0)
    gt_pitch = rng.normal(0.0, 0.6, 200)
    gt = np.stack([tilted(p) for p in gt_pitch])
    offset = ground_normal_errors(np.stack([tilted(p + 0.5) for p in gt_pitch]), gt)  # follows every frame, 0.5 deg off
    assert offset["pitch"]["bias_deg"] == pytest.approx(0.5) and offset["pitch"]["corr"] == pytest.approx(1.0)
    assert offset["pitch"]["pred_std_deg"] == pytest.approx(offset["pitch"]["gt_std_deg"])
    assert offset["mean_deg"] == pytest.approx(0.5)
    assert offset["pitch"]["error_std_deg"] == pytest.approx(0.0, abs=1e-9)  # all of its error is the offset
    assert offset["offset_removed_mean_deg"] == pytest.approx(0.0, abs=1e-6)
    prior = ground_normal_errors(np.tile([0.0, -1.0, 0.0], (200, 1)), gt)  # the prior: no spread, no correlation
    assert prior["pitch"]["corr"] is None and prior["pitch"]["pred_std_deg"] == 0.0
    assert prior["pitch"]["rmse_deg"] == pytest.approx(np.sqrt((gt_pitch ** 2).mean()))
    assert prior["roll"]["rmse_deg"] == pytest.approx(0.0, abs=1e-9)
    assert prior["pitch"]["error_std_deg"] == pytest.approx(prior["pitch"]["gt_std_deg"])  # the prior's error sd: GT's spread
    p = prior["pitch"]
    assert p["rmse_deg"] ** 2 == pytest.approx(p["bias_deg"] ** 2 + p["error_std_deg"] ** 2)


def test_error_without_the_constant_offsets_keeps_only_per_frame_errors():
    import torch

    from roadsfm.geometry import tilt_normals

    rng = np.random.default_rng(1)
    gt_pitch = rng.normal(0.0, 0.6, 100)
    gt = np.stack([tilted(p) for p in gt_pitch])
    off = tilt_normals(tilt_normals(torch.from_numpy(gt), 0.5, "pitch"), -0.3, "roll")
    errors = ground_normal_errors(off.numpy(), gt)
    assert errors["pitch"]["bias_deg"] == pytest.approx(0.5, abs=1e-3) and errors["roll"]["bias_deg"] == pytest.approx(-0.3, abs=1e-3)
    assert errors["mean_deg"] == pytest.approx(np.hypot(0.5, 0.3), abs=1e-3)
    assert errors["offset_removed_mean_deg"] == pytest.approx(0.0, abs=1e-3)
    noisy = tilt_normals(off, 0.2, "pitch")[:50]  # half the frames 0.2 deg further: only that is per-frame error
    mixed = ground_normal_errors(np.concatenate([noisy.numpy(), off[50:].numpy()]), gt)
    assert mixed["offset_removed_mean_deg"] == pytest.approx(0.1, abs=2e-3)


def _plane_scene(outlier_fraction: float, seed: int = 0):
    """Depth (H, W) of the plane with normal tilted(1.5 deg), h = 1.6, and some road pixels lifted 0.5..2 m."""
    import torch

    K = kitti_like_intrinsics(320, 96)
    n, h = tilted(1.5), 1.6
    depth = plane_depth(torch.tensor(np.linalg.inv(K))[None], torch.tensor(n)[None], torch.tensor([h]), (96, 320))[0, 0].numpy()
    mask = np.isfinite(depth) & (depth < 40)
    depth = np.where(mask, depth, 0.0)
    rng = np.random.default_rng(seed)
    lifted = mask & (rng.random(depth.shape) < outlier_fraction)
    depth[lifted] *= rng.uniform(0.5, 0.8, lifted.sum())  # points well off the plane
    return depth, mask, K, n, h


def test_ransac_plane_from_depth_recovers_the_plane_despite_outliers():
    depth, mask, K, n, h = _plane_scene(0.25)
    plane = plane_from_depth(depth, mask, K)
    assert plane is not None
    assert normal_angle_deg(plane[0], n)[0] < 0.05 and plane[1] == pytest.approx(h, abs=0.01)


def test_frame_with_inlier_ratio_below_0_6_is_discarded():
    depth, mask, K, _, _ = _plane_scene(0.5)
    assert plane_from_depth(depth, mask, K) is None


def test_fitted_normal_points_up_with_positive_height():
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-5, 5, 300), np.full(300, 1.7), rng.uniform(5, 30, 300)])
    n, h, ratio = fit_plane_ransac(pts)
    assert n[1] == pytest.approx(-1.0) and h == pytest.approx(1.7) and ratio == 1.0


def test_kitti_road_calibration_gives_a_level_plane_1_6_m_below():
    n, h = plane_from_calibration(ROAD_CALIB)
    assert 1.55 < h < 1.70
    assert normal_angle_deg(n, np.array([0.0, -1.0, 0.0]))[0] < 2.0
    assert np.linalg.norm(n) == pytest.approx(1.0)
