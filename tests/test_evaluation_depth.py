"""The one depth scorer: the standard formulas on hand-computed values, the Eigen protocol as Monodepth2 runs
it (disparity resize to the GT size, Garg crop, 1e-3..80 m, clamping, per-image median ratio / height scale),
and training validation scoring an image exactly as evaluate.py does."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from roadsfm.evaluation.depth import (
    compute_depth_errors,
    eigen_errors_by_mode,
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


@pytest.mark.parametrize("pred_size, gt_size", [((24, 80), (75, 248)), ((75, 248), (24, 80))])
def test_disparity_resize_samples_as_monodepth2s_cv2_inter_linear(pred_size, gt_size):
    cv2 = pytest.importorskip("cv2")
    rng = np.random.default_rng(3)
    pred = rng.uniform(1.0, 80.0, pred_size)
    ours = resize_prediction(pred, gt_size)
    theirs = 1.0 / cv2.resize(1.0 / pred, gt_size[::-1], interpolation=cv2.INTER_LINEAR)
    np.testing.assert_allclose(ours, theirs, rtol=1e-5)


def test_median_ratio_averages_the_two_middle_values_of_an_even_count():
    gt = np.array([[2.0, 4.0, 6.0, 8.0]])  # median 5 (torch.median's lower middle would give 4)
    _, ratio = eigen_image_errors(gt, np.ones((1, 4)), "median", crop=None)
    assert ratio == pytest.approx(5.0)


def test_protocol_pinned_on_a_kitti_sized_image():
    # 375x1242 GT, constant 20 m inside the Garg crop, 95 m (out of range) in a band of it, and a 5 m wall outside
    # the crop that must be ignored; prediction at 640x192, 10 m everywhere except a far left quarter at 40 m.
    gt = np.zeros((375, 1242))
    gt[153:371, 44:1197] = 20.0
    gt[153:160, 44:1197] = 95.0
    gt[:100] = 5.0
    pred = np.full((192, 640), 10.0)
    pred[:, :160] = 40.0
    errors, ratio = eigen_image_errors(gt, pred, "median")
    up = resize_prediction(pred, (375, 1242))
    valid = np.zeros((375, 1242), dtype=bool)
    valid[160:371, 44:1197] = True
    scaled = np.clip(up[valid] * (20.0 / np.median(up[valid])), 1e-3, 80.0)
    assert ratio == pytest.approx(2.0)  # most valid pixels predict 10 m against 20 m
    assert errors["abs_rel"] == pytest.approx(np.mean(np.abs(scaled - 20.0) / 20.0), rel=1e-9)
    assert 0.5 < errors["abs_rel"] < 0.8  # the far quarter is 4x too far after scaling: about a quarter at 3.0
    metric, _ = eigen_image_errors(gt, pred, "height")
    assert metric["abs_rel"] == pytest.approx(np.mean(np.abs(np.clip(up[valid], 1e-3, 80) - 20.0) / 20.0), rel=1e-9)


def test_training_validation_scores_an_image_as_evaluate_does():
    from roadsfm.metrics import TrainingValidationMetrics

    rng = np.random.default_rng(4)
    gt = np.where(rng.random((2, 64, 160)) < 0.3, rng.uniform(2, 70, (2, 64, 160)), 0.0)
    raw = torch.as_tensor(rng.uniform(0.5, 30, (2, 1, 32, 80)), dtype=torch.float32)
    height = torch.tensor([1.5, 1.8])
    batch = {"has_depth_gt": torch.tensor([True, True]), "depth_gt": torch.as_tensor(gt, dtype=torch.float32)[:, None]}
    metric = TrainingValidationMetrics()
    metric.update(batch, {"raw_depth": [raw], "height": height}, frame_ids=[0, -1], camera_height=1.65)
    logged = metric.compute()
    for mode in ("median", "height"):
        per_image = [
            eigen_errors_by_mode(gt[i].astype(np.float32), raw[i, 0].numpy(), (raw[i, 0] * 1.65 / height[i]).numpy())[mode][0]
            for i in range(2)
        ]
        for key in ("abs_rel", "rmse", "a1"):
            assert float(logged[f"depth/{mode}/{key}"]) == pytest.approx(np.mean([e[key] for e in per_image]), rel=1e-5)
