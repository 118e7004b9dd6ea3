"""Depth metrics: the standard formulas on hand-computed values, the Eigen protocol (Garg crop, range,
clamping, disparity resize, median / height scale) and per-image averaging in DepthMetrics."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from roadsfm.evaluation.depth import (
    DepthMetrics,
    compute_depth_errors,
    eigen_image_errors,
    evaluate_eigen_depth,
    garg_crop_mask,
    resize_prediction,
)


def test_errors_match_hand_computed_values():
    e = compute_depth_errors(np.array([2.0, 4.0]), np.array([2.0, 5.0]))
    assert e["abs_rel"] == pytest.approx(0.125)  # (0 + 1/4) / 2
    assert e["sq_rel"] == pytest.approx(0.125)  # (0 + 1/4) / 2
    assert e["rmse"] == pytest.approx(np.sqrt(0.5))
    assert e["rmse_log"] == pytest.approx(abs(np.log(0.8)) / np.sqrt(2))
    # max(4/5, 5/4) = 1.25 is not < 1.25, but is < 1.25^2
    assert (e["a1"], e["a2"], e["a3"]) == (0.5, 1.0, 1.0)


def test_numpy_and_torch_inputs_give_the_same_errors():
    rng = np.random.default_rng(0)
    gt = rng.uniform(1, 80, 500)
    pred = gt * rng.uniform(0.7, 1.4, 500)
    a = compute_depth_errors(gt, pred)
    b = compute_depth_errors(torch.tensor(gt, dtype=torch.float32), torch.tensor(pred, dtype=torch.float32))
    assert all(a[k] == pytest.approx(b[k], rel=1e-5) for k in a)


def test_nonpositive_depth_is_rejected():
    with pytest.raises(ValueError, match="positive"):
        compute_depth_errors(np.array([1.0, 2.0]), np.array([0.0, 2.0]))


def test_garg_crop_is_monodepth2s_rows_153_371_columns_44_1197_on_375x1242():
    mask = garg_crop_mask(375, 1242)
    rows, cols = np.nonzero(mask)
    assert (rows.min(), rows.max() + 1, cols.min(), cols.max() + 1) == (153, 371, 44, 1197)


def test_median_scaling_removes_a_global_scale_and_reports_its_ratio():
    rng = np.random.default_rng(1)
    gt = rng.uniform(2, 70, (375, 1242))
    errors, ratio = eigen_image_errors(gt, gt * 3.0, "median")
    assert ratio == pytest.approx(1 / 3)
    assert errors["abs_rel"] == pytest.approx(0.0, abs=1e-12) and errors["a1"] == 1.0


def test_height_mode_uses_the_metric_prediction_unscaled():
    gt = np.full((40, 60), 10.0)
    errors, ratio = eigen_image_errors(gt, np.full((40, 60), 12.0), "height", crop=None)
    assert ratio == 1.0 and errors["abs_rel"] == pytest.approx(0.2)


def test_predictions_are_clamped_to_80_m():
    gt = np.full((10, 10), 50.0)
    errors, _ = eigen_image_errors(gt, np.full((10, 10), 200.0), "height", crop=None)
    assert errors["abs_rel"] == pytest.approx(30.0 / 50.0)


def test_gt_outside_the_valid_range_is_ignored():
    gt = np.full((10, 10), 10.0)
    gt[:5] = 95.0  # beyond 80 m: not evaluated
    gt[5, :] = 0.0  # no measurement
    errors, _ = eigen_image_errors(gt, np.full((10, 10), 10.0), "height", crop=None)
    assert errors["abs_rel"] == 0.0


def test_prediction_is_resized_as_disparity():
    pred = np.array([[1.0, 4.0]])  # disparity 1, 0.25
    up = resize_prediction(pred, (1, 4))
    # bilinear on disparity with pixel-edge alignment: column 1 = 0.75 * 1 + 0.25 * 0.25 = 0.8125
    assert up[0, 1] == pytest.approx(1 / 0.8125)
    assert up[0, 0] == pytest.approx(1.0) and up[0, 3] == pytest.approx(4.0)


def test_eigen_average_is_over_images_with_ratio_statistics():
    gts = [np.full((20, 20), 10.0), np.full((20, 20), 20.0)]
    preds = [np.full((10, 10), 5.0), np.full((10, 10), 5.0)]
    out = evaluate_eigen_depth(gts, preds, "median", crop=None)
    assert out["images"] == 2 and out["abs_rel"] == pytest.approx(0.0, abs=1e-12)
    assert out["ratio_median"] == pytest.approx(3.0) and out["ratio_std"] == pytest.approx(1.0)


def test_image_without_valid_gt_is_an_error_naming_it():
    with pytest.raises(ValueError, match="image 1"):
        evaluate_eigen_depth([np.ones((5, 5)), np.zeros((5, 5))], [np.ones((5, 5))] * 2, "median", crop=None)


def _two_images():
    # image 0: 100 pixels, abs_rel 0.5; image 1: 4 valid pixels, abs_rel 0: per-image mean 0.25, pooled ~0.48
    gt = torch.full((2, 1, 10, 10), 10.0)
    pred = torch.full((2, 1, 10, 10), 15.0)
    gt[1] = 0.0
    gt[1, 0, :2, :2] = 15.0
    return gt, pred


def test_depth_metric_averages_per_image_not_per_pixel():
    gt, pred = _two_images()
    metric = DepthMetrics(scale_mode="height")
    metric.update(gt, pred)
    out = metric.compute()
    assert out["images"] == 2
    assert float(out["abs_rel"]) == pytest.approx(0.25)


def test_depth_metric_median_mode_matches_the_eigen_function():
    rng = np.random.default_rng(2)
    gt = rng.uniform(2, 70, (3, 30, 40))
    gt[:, :5] = 0
    pred = gt * rng.uniform(0.5, 2.0, (3, 30, 40))
    metric = DepthMetrics(scale_mode="median")
    metric.update(torch.tensor(gt), torch.tensor(pred))
    ref = evaluate_eigen_depth(list(gt), list(pred), "median", crop=None)
    out = metric.compute()
    for key in ("abs_rel", "rmse", "a1", "ratio_median", "ratio_std"):
        assert float(out[key]) == pytest.approx(ref[key], rel=1e-9)


def test_depth_metric_states_merge_like_ddp_reduction():
    gt, pred = _two_images()
    a, b, both = DepthMetrics("median"), DepthMetrics("median"), DepthMetrics("median")
    a.update(gt[:1], pred[:1])
    b.update(gt[1:], pred[1:])
    both.update(gt, pred)
    a.merge_state(b)
    merged, ref = a.compute(), both.compute()
    assert all(float(merged[k]) == pytest.approx(float(ref[k])) for k in ref)


def test_depth_metric_shape_mismatch_names_the_arguments():
    with pytest.raises(ValueError, match="gt and pred"):
        DepthMetrics().update(torch.ones(1, 1, 4, 4), torch.ones(1, 1, 4, 5))
