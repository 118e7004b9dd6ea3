"""Road-homography metrics, the ORB / SIFT + RANSAC baselines and the validation pairs, on a rendered road
with a known exact homography."""

from __future__ import annotations

import numpy as np
import pytest

from roadsfm.evaluation.baselines import estimate_road_homography, match_features
from roadsfm.evaluation.homography import (
    apply_homography,
    dense_homography_error,
    reprojection_error,
    reprojection_errors,
    summarise_pair_errors,
)
from roadsfm.evaluation.pairs import (
    HomographyPair,
    build_homography_pairs,
    is_evenly_spread,
    load_pairs,
    make_pair,
    save_pairs,
    score_on_pairs,
)
from roadsfm.evaluation.scenes import make_road_pair

SHIFT_3_4 = np.array([[1.0, 0, 3.0], [0, 1.0, 4.0], [0, 0, 1.0]])  # moves every pixel by 5 px


@pytest.fixture(scope="module")
def road():
    return make_road_pair(seed=0)


def test_exact_homography_has_zero_reprojection_error():
    H = np.array([[1.01, 0.02, 3.0], [-0.01, 0.99, -2.0], [1e-5, 2e-5, 1.0]])
    pts = np.random.default_rng(0).uniform(0, 600, (40, 2))
    err = reprojection_error(H, pts, apply_homography(H, pts))
    assert err["mean_px"] == pytest.approx(0.0, abs=1e-9) and err["median_px"] == pytest.approx(0.0, abs=1e-9)


def test_a_5px_shift_has_5px_reprojection_error():
    pts = np.random.default_rng(1).uniform(0, 600, (40, 2))
    assert reprojection_errors(SHIFT_3_4, pts, pts) == pytest.approx(np.full(40, 5.0))


def test_dense_error_of_a_shift_over_road_pixels_is_5px():
    mask = np.zeros((50, 80), bool)
    mask[30:, 10:70] = True
    assert dense_homography_error(SHIFT_3_4, np.eye(3), mask) == pytest.approx(5.0)
    assert dense_homography_error(np.eye(3), np.eye(3), mask) == 0.0


def test_point_shapes_are_checked_by_name():
    with pytest.raises(ValueError, match="pts_t"):
        reprojection_errors(np.eye(3), np.zeros((4, 3)), np.zeros((4, 2)))


def test_summary_averages_pairs_equally_and_counts_them():
    s = summarise_pair_errors([1.0, 3.0], np.array([1.0, 1.0, 1.0, 3.0]))
    assert s == {"mean_px": 2.0, "median_px": 1.0, "pairs": 2}
    assert summarise_pair_errors([])["pairs"] == 0


def test_rendered_pair_is_consistent_with_its_exact_homography(road):
    # the road of frame t, rebuilt from frame s through the exact H, differs by a few grey levels only
    from roadsfm.evaluation.report import warp_with_homography

    warped, valid = warp_with_homography(road.image_s, road.H, road.image_t.shape[:2])
    keep = road.road_mask_t & valid
    assert keep.sum() > 10000
    assert np.abs(warped.astype(float) - road.image_t.astype(float))[keep].mean() < 8.0


@pytest.mark.parametrize("method, max_dense_px", [("sift", 0.6), ("orb", 2.0)])
def test_baseline_recovers_the_road_homography(road, method, max_dense_px):
    est = estimate_road_homography(road.image_t, road.image_s, road.road_mask_t, road.road_mask_s, method)
    assert est.ok and est.inliers.sum() >= 20
    assert dense_homography_error(est.H, road.H, road.road_mask_t) < max_dense_px


def test_baseline_keypoints_lie_on_the_road(road):
    pts_t, _ = match_features(road.image_t, road.image_s, road.road_mask_t, road.road_mask_s, "orb")
    u, v = np.round(pts_t[:, 0]).astype(int), np.round(pts_t[:, 1]).astype(int)
    assert len(pts_t) > 20 and road.road_mask_t[v, u].all()


def test_baseline_on_a_textureless_road_fails_cleanly(road):
    blank = np.full_like(road.image_t, 128)
    est = estimate_road_homography(blank, blank, road.road_mask_t, None, "sift")
    assert not est.ok and est.H is None


def test_mask_of_wrong_shape_is_an_error(road):
    with pytest.raises(ValueError, match="mask_t"):
        match_features(road.image_t, road.image_s, np.ones((5, 5), bool), None, "orb")


def test_clustered_points_are_not_evenly_spread():
    mask = np.zeros((100, 200), bool)
    mask[40:, 20:180] = True
    cluster = np.random.default_rng(0).uniform([20, 40], [50, 60], (80, 2))
    spread = np.stack(np.meshgrid(np.linspace(25, 175, 8), np.linspace(45, 95, 6)), -1).reshape(-1, 2)
    assert not is_evenly_spread(cluster, mask)
    assert is_evenly_spread(spread, mask)


def test_validation_pair_keeps_sub_half_pixel_inliers(road):
    pair = make_pair(1, 0, road.image_t, road.image_s, road.road_mask_t, road.road_mask_s)
    assert pair is not None and len(pair.pts_t) > 50
    # the kept correspondences agree with the exact road homography to well under a pixel
    assert reprojection_error(road.H, pair.pts_t, pair.pts_s)["mean_px"] < 0.5


def test_pairs_are_built_between_consecutive_frames_and_bad_ones_dropped(road):
    blank = np.full_like(road.image_t, 128)
    frames = [("a", road.image_s, road.road_mask_s), ("b", road.image_t, road.road_mask_t), ("c", blank, road.road_mask_t)]
    pairs = build_homography_pairs(frames)
    assert [(p.target, p.source) for p in pairs] == [("b", "a")]


def test_pairs_round_trip_through_npz(tmp_path):
    rng = np.random.default_rng(0)
    pairs = [HomographyPair(f"09/{k:06d}", f"09/{k - 1:06d}", rng.normal(size=(n, 2)), rng.normal(size=(n, 2)), np.eye(3) * k)
             for k, n in ((1, 60), (2, 75))]
    path = save_pairs(tmp_path / "pairs.npz", pairs)
    back = load_pairs(path)
    assert [(p.target, p.source, len(p.pts_t)) for p in back] == [("09/000001", "09/000000", 60), ("09/000002", "09/000001", 75)]
    assert np.array_equal(back[1].pts_s, pairs[1].pts_s) and np.array_equal(back[1].H_ransac, pairs[1].H_ransac)
    assert [p.name for p in tmp_path.iterdir()] == ["pairs.npz"]  # no temporary file left behind


def test_missing_pairs_file_says_how_to_build_it(tmp_path):
    with pytest.raises(FileNotFoundError, match="build_homography_pairs"):
        load_pairs(tmp_path / "none.npz")


def test_scoring_counts_failures_and_scores_them_with_the_identity():
    pts = np.array([[10.0, 20.0], [30.0, 40.0]])
    pairs = [HomographyPair(1, 0, pts, pts + [3.0, 4.0], np.eye(3)), HomographyPair(2, 1, pts, pts + [6.0, 8.0], np.eye(3))]
    entry, per_pair = score_on_pairs(pairs, [SHIFT_3_4, None])
    assert per_pair == pytest.approx([0.0, 10.0])
    assert entry == {"mean_px": 5.0, "median_px": 5.0, "pairs": 2, "failures": 1}
