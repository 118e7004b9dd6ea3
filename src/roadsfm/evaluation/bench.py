"""Throughput of the evaluation code: the KITTI odometry metric on real GT 09, the Eigen depth protocol,
ORB-VO, and the ORB / SIFT road-homography baselines and pair building at 640x192. `python -m roadsfm.evaluation.bench`."""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

from .baselines import OrbVisualOdometry, estimate_road_homography
from .depth import evaluate_eigen_depth
from .odometry import kitti_odometry_errors, read_pose_file
from .pairs import make_pair
from .scenes import make_road_pair

REPO = Path(__file__).resolve().parents[3]
FIXTURES = REPO / "tests" / "fixtures" / "kitti_odometry"
BENCH_SIZE = (192, 640)  # (H, W): the paper's working resolution


def _median_rate(fn, items: int, runs: int) -> tuple[float, list[float]]:
    """Median over `runs` of items / seconds of one call of fn()."""
    rates = []
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        rates.append(items / (time.perf_counter() - start))
    return statistics.median(rates), rates


def benchmark_evaluation(runs: int = 5, odometry_dir: Path = FIXTURES) -> dict:
    """Frames/s or pairs/s (median of `runs`) of each evaluation step; `odometry_dir` holds gt/09.txt,
    results/kitti_odom_eval_example_1/09.txt and sequences/06 (image_0, calib.txt) as in tests/fixtures."""
    from ..data.io import read_image
    from ..data.kitti.calib import read_odometry_calib

    out: dict = {"runs": runs, "opencv": cv2.__version__, "threads": cv2.getNumThreads()}
    gt = read_pose_file(odometry_dir / "gt" / "09.txt")[0]
    pred = read_pose_file(odometry_dir / "results" / "kitti_odom_eval_example_1" / "09.txt")[0]
    for align in ("none", "scale", "7dof"):
        rate, _ = _median_rate(lambda: kitti_odometry_errors(gt, pred, align=align), len(gt), runs)
        out[f"kitti_odometry_metric_{align}_frames_per_s"] = rate

    # Eigen depth protocol on KITTI-sized GT (375x1242, about 16k velodyne pixels) from 640x192 predictions
    rng = np.random.default_rng(0)
    gt_depth = np.where(rng.random((375, 1242)) < 0.035, rng.uniform(2, 79, (375, 1242)), 0.0)
    pred_depth = rng.uniform(2, 79, BENCH_SIZE)
    reps = 20
    for mode in ("median", "height"):
        out[f"eigen_depth_{mode}_images_per_s"], _ = _median_rate(
            lambda: evaluate_eigen_depth([gt_depth] * reps, [pred_depth] * reps, mode), reps, runs)

    seq = odometry_dir / "sequences" / "06"
    images = [read_image(p) for p in sorted((seq / "image_0").glob("*.png"))]
    K_full = read_odometry_calib(seq / "calib.txt").K(0)
    h0, w0 = images[0].shape[:2]
    from ..geometry import resize_intrinsics

    small = [cv2.resize(im, BENCH_SIZE[::-1], interpolation=cv2.INTER_AREA) for im in images]
    K_small = resize_intrinsics(K_full, (h0, w0), BENCH_SIZE)
    out["orb_vo_640x192_frames_per_s"], _ = _median_rate(lambda: OrbVisualOdometry(K_small).run(small), len(small), runs)
    out[f"orb_vo_{w0}x{h0}_frames_per_s"], _ = _median_rate(lambda: OrbVisualOdometry(K_full).run(images), len(images), runs)

    road = make_road_pair(BENCH_SIZE[1], BENCH_SIZE[0], seed=0)
    args = (road.image_t, road.image_s, road.road_mask_t, road.road_mask_s)
    for method in ("orb", "sift"):
        reps = 10
        rate, _ = _median_rate(lambda: [estimate_road_homography(*args, method=method) for _ in range(reps)], reps, runs)
        out[f"{method}_ransac_homography_640x192_pairs_per_s"] = rate
    reps = 10
    out["pair_building_sift_640x192_pairs_per_s"], _ = _median_rate(
        lambda: [make_pair(1, 0, *args) for _ in range(reps)], reps, runs)
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--odometry-dir", type=Path, default=FIXTURES)
    args = parser.parse_args(argv)
    print(json.dumps(benchmark_evaluation(args.runs, args.odometry_dir), indent=2))


if __name__ == "__main__":
    main()
