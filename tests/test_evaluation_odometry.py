"""KITTI odometry metric: against a slow loop transcription of the devkit on real KITTI trajectories, and
the invariants of alignment; pose-file reading and its errors."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from roadsfm.evaluation.odometry import (
    PoseFileError,
    chain_relative_poses,
    frame_pair_errors,
    kitti_odometry_errors,
    read_pose_file,
    umeyama_alignment,
    write_pose_file,
)

FIXTURES = Path(__file__).parent / "fixtures" / "kitti_odometry"


def loop_devkit_errors(gt: dict[int, np.ndarray], pred: dict[int, np.ndarray]) -> tuple[float, float, int]:
    """The devkit written out plainly (frames as dict keys, as kitti-odom-eval keeps them): returns
    (t_err %, r_err deg/100 m, segments). Both inputs already re-based and aligned."""
    frames = sorted(gt)
    dist = [0.0]
    for a, b in zip(frames[:-1], frames[1:]):
        dist.append(dist[-1] + float(np.linalg.norm(gt[a][:3, 3] - gt[b][:3, 3])))
    t_errs, r_errs = [], []
    for first in range(0, len(frames), 10):
        for length in (100, 200, 300, 400, 500, 600, 700, 800):
            last = -1
            for i in range(first, len(dist)):
                if dist[i] > dist[first] + length:
                    last = i
                    break
            if last == -1 or frames[first] not in pred or frames[last] not in pred:
                continue
            g = np.linalg.inv(gt[frames[first]]) @ gt[frames[last]]
            p = np.linalg.inv(pred[frames[first]]) @ pred[frames[last]]
            e = np.linalg.inv(p) @ g
            a, b, c = e[0, 0], e[1, 1], e[2, 2]
            d = 0.5 * (a + b + c - 1.0)
            r_errs.append(np.arccos(max(min(d, 1.0), -1.0)) / length)
            t_errs.append(np.sqrt(e[0, 3] ** 2 + e[1, 3] ** 2 + e[2, 3] ** 2) / length)
    return 100.0 * float(np.mean(t_errs)), float(np.mean(r_errs)) * 180.0 / np.pi * 100.0, len(t_errs)


def loop_rebase_and_scale(gt_all: np.ndarray, pred: np.ndarray, frames: np.ndarray, align: str):
    """Re-base to the prediction's first frame and (optionally) scale-align, frame by frame."""
    ref = frames[0]
    g = {i: np.linalg.inv(gt_all[ref]) @ gt_all[i] for i in range(len(gt_all))}
    p = {int(f): np.linalg.inv(pred[0]) @ pred[k] for k, f in enumerate(frames)}
    if align == "scale":
        num = sum(float(p[f][:3, 3] @ g[f][:3, 3]) for f in p)
        den = sum(float(p[f][:3, 3] @ p[f][:3, 3]) for f in p)
        for f in p:
            p[f] = p[f].copy()
            p[f][:3, 3] *= num / den
    return g, p


@pytest.fixture(scope="module")
def gt09():
    return read_pose_file(FIXTURES / "gt" / "09.txt")[0]


@pytest.mark.parametrize("align", ["none", "scale"])
def test_fast_metric_equals_loop_devkit_on_real_example_1_seq09(gt09, align):
    pred, frames, _ = read_pose_file(FIXTURES / "results" / "kitti_odom_eval_example_1" / "09.txt")
    fast = kitti_odometry_errors(gt09, pred, align=align)
    t_ref, r_ref, n_ref = loop_devkit_errors(*loop_rebase_and_scale(gt09, pred, frames, align))
    assert fast["segments"] == n_ref == 958
    assert fast["t_err"] == pytest.approx(t_ref, rel=1e-9)
    assert fast["r_err"] == pytest.approx(r_ref, rel=1e-9)


def test_example_1_seq09_values_are_the_near_metric_ones(gt09):
    # example_1 is near metric (scale about 1): t_err below 3 % with and without scale alignment
    pred = read_pose_file(FIXTURES / "results" / "kitti_odom_eval_example_1" / "09.txt")[0]
    none, scaled = kitti_odometry_errors(gt09, pred, "none"), kitti_odometry_errors(gt09, pred, "scale")
    assert none["t_err"] == pytest.approx(2.607, abs=5e-3)
    assert none["r_err"] == pytest.approx(0.288, abs=5e-3)
    assert scaled["scale"] == pytest.approx(0.997, abs=1e-3)


def test_indexed_prediction_is_matched_to_gt_by_frame_index(gt09):
    pred, frames, indexed = read_pose_file(FIXTURES / "results" / "kitti_odom_eval_example_0" / "09.txt")
    assert indexed and frames[0] == 2 and frames[-1] == 1590
    fast = kitti_odometry_errors(gt09, pred, align="scale", pred_frames=frames)
    t_ref, r_ref, n_ref = loop_devkit_errors(*loop_rebase_and_scale(gt09, pred, frames, "scale"))
    assert fast["segments"] == n_ref
    assert fast["t_err"] == pytest.approx(t_ref, rel=1e-9)
    assert fast["r_err"] == pytest.approx(r_ref, rel=1e-9)
    assert fast["frames_missing"] == 2 and "1589 of 1591" in fast["note"]


def test_shorter_prediction_skips_segments_needing_missing_frames(gt09):
    pred, frames, indexed = read_pose_file(FIXTURES / "results" / "sfmlearner_pytorch_ruijieren98" / "09.txt")
    assert not indexed and len(pred) == 1588
    fast = kitti_odometry_errors(gt09, pred, align="scale", pred_frames=frames)
    t_ref, r_ref, n_ref = loop_devkit_errors(*loop_rebase_and_scale(gt09, pred, frames, "scale"))
    full_segments = kitti_odometry_errors(gt09, gt09)["segments"]
    assert fast["segments"] == n_ref < full_segments
    assert fast["t_err"] == pytest.approx(t_ref, rel=1e-9)
    assert fast["frames_missing"] == 3


def test_prediction_of_other_length_without_frames_is_an_error(gt09):
    with pytest.raises(ValueError, match="pred_frames"):
        kitti_odometry_errors(gt09, gt09[:-3])


def test_gt_against_itself_has_zero_errors(gt09):
    res = kitti_odometry_errors(gt09, gt09)
    assert res["t_err"] == pytest.approx(0.0, abs=1e-9)
    assert res["r_err"] == pytest.approx(0.0, abs=1e-6)
    assert res["ate"] == pytest.approx(0.0, abs=1e-9)


def straight_line(n: int, step: float = 1.0) -> np.ndarray:
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 2, 3] = np.arange(n) * step
    return poses


def test_scaled_straight_line_has_the_known_t_err_and_zero_after_scale_alignment():
    gt = straight_line(1000)  # 999 m, 1 m steps: the last frame of a segment is L + 1 m from its first
    pred = gt.copy()
    pred[:, :3, 3] *= 0.5
    raw = kitti_odometry_errors(gt, pred)
    segs = [(f, L) for f in range(0, 1000, 10) for L in range(100, 900, 100) if f + L + 1 < 1000]
    expected = 100.0 * np.mean([0.5 * (L + 1) / L for _, L in segs])
    assert raw["segments"] == len(segs)
    assert raw["t_err"] == pytest.approx(expected, rel=1e-12)
    aligned = kitti_odometry_errors(gt, pred, align="scale")
    assert aligned["scale"] == pytest.approx(2.0)
    assert aligned["t_err"] == pytest.approx(0.0, abs=1e-9)


def test_rotated_scaled_gt_has_zero_errors_after_7dof(gt09):
    rng = np.random.default_rng(3)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = 0.7
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(angle) * Kx + (1 - np.cos(angle)) * Kx @ Kx
    A = np.eye(4)
    A[:3, :3], A[:3, 3] = R, [5.0, -2.0, 30.0]
    pred = gt09.copy()
    pred[:, :3, 3] *= 1 / 21.0  # a monocular estimate's arbitrary scale
    pred = A @ pred
    res = kitti_odometry_errors(gt09, pred, align="7dof")
    assert res["scale"] == pytest.approx(21.0, rel=1e-9)
    assert res["t_err"] == pytest.approx(0.0, abs=1e-7)
    assert res["ate"] == pytest.approx(0.0, abs=1e-6)
    assert kitti_odometry_errors(gt09, pred, align="none")["t_err"] > 50.0


def test_umeyama_recovers_a_known_similarity():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(50, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    dst = 2.5 * src @ R.T + np.array([1.0, 2.0, 3.0])
    R_est, t_est, c_est = umeyama_alignment(src, dst)
    assert np.allclose(R_est, R, atol=1e-10) and np.allclose(t_est, [1, 2, 3]) and c_est == pytest.approx(2.5)


def test_sequence_shorter_than_100m_gives_a_labelled_empty_result(gt09):
    short = gt09[:60]
    res = kitti_odometry_errors(short, short)
    assert res["segments"] == 0 and res["t_err"] is None and res["r_err"] is None
    assert "shorter than the shortest segment" in res["note"]
    assert res["ate"] == pytest.approx(0.0, abs=1e-9)


def test_sequence_04_shorter_than_400m_has_no_long_segments():
    gt = read_pose_file(FIXTURES / "gt" / "04.txt")[0]
    res = kitti_odometry_errors(gt, gt)
    assert res["per_length"]["300"]["segments"] > 0
    assert res["per_length"]["400"]["segments"] == 0 and res["per_length"]["400"]["t_err"] is None


def test_metric_on_1591_frames_takes_under_half_a_second(gt09):
    pred = read_pose_file(FIXTURES / "results" / "kitti_odom_eval_example_1" / "09.txt")[0]
    start = time.perf_counter()
    kitti_odometry_errors(gt09, pred, align="7dof")
    assert time.perf_counter() - start < 0.5


def test_wrong_value_count_names_file_and_line(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_text(" ".join(["1", "0", "0", "0", "0", "1", "0", "0", "0", "0", "1", "0"]) + "\n1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(PoseFileError, match=r"bad\.txt, line 2: 11 values"):
        read_pose_file(path)


def test_non_rigid_matrix_names_file_and_line(tmp_path):
    path = tmp_path / "scaled.txt"
    path.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n2 0 0 0 0 2 0 0 0 0 2 0\n")
    with pytest.raises(PoseFileError, match=r"scaled\.txt, line 2: the pose is not a rotation"):
        read_pose_file(path)


def test_non_rigid_array_is_rejected():
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[1, 0, 1] = 0.1  # shear
    with pytest.raises(PoseFileError, match="pose 1 is not a rotation"):
        kitti_odometry_errors(poses, poses)


def test_written_pose_file_reads_back(tmp_path, gt09):
    write_pose_file(tmp_path / "p.txt", gt09[:20])
    poses, frames, indexed = read_pose_file(tmp_path / "p.txt")
    assert np.allclose(poses, gt09[:20], atol=1e-8) and not indexed and list(frames) == list(range(20))


def test_chaining_relative_motions_rebuilds_the_trajectory(gt09):
    prev_T_t = np.linalg.inv(gt09[:-1]) @ gt09[1:]  # T_{t->t-1} = inv(0_T_{t-1}) 0_T_t
    rebuilt = chain_relative_poses(prev_T_t[:200])
    assert np.allclose(rebuilt, np.linalg.inv(gt09[0]) @ gt09[:201], atol=1e-6)


def _scaled_steps_with_yaw_gain(gt: np.ndarray, scale: float, gain: float) -> np.ndarray:
    """gt's trajectory rebuilt from its frame-to-frame motions with each translation times `scale` and each
    motion's yaw (rotation about the camera's y) times `gain`, the pitch and roll kept."""
    rel = np.linalg.inv(gt[:-1]) @ gt[1:]
    out = rel.copy()
    for i, T in enumerate(rel):
        yaw = np.arctan2(T[0, 2], T[2, 2])
        c, s = np.cos((gain - 1.0) * yaw), np.sin((gain - 1.0) * yaw)
        extra = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # more yaw about y
        out[i, :3, :3] = extra @ T[:3, :3]
        out[i, :3, 3] = scale * T[:3, 3]
    return chain_relative_poses(out)


def test_frame_pair_errors_of_gt_against_itself_are_zero(gt09):
    e = frame_pair_errors(gt09[:300], gt09[:300])
    assert e["pairs"] > 250 and e["step_scale"] == pytest.approx(1.0)
    assert e["rpe_t_m"] < 1e-6 and e["rpe_r_deg"] < 1e-4 and e["yaw_gain"] == pytest.approx(1.0)


def test_frame_pair_errors_recover_a_known_step_scale_and_yaw_gain(gt09):
    gt = np.linalg.inv(gt09[0]) @ gt09[:600]
    e = frame_pair_errors(gt, _scaled_steps_with_yaw_gain(gt, scale=1.18, gain=0.6))
    assert e["turning_pairs"] > 20
    assert e["step_scale"] == pytest.approx(1.18, rel=1e-6)
    assert e["yaw_gain"] == pytest.approx(0.6, abs=0.01)
    # the trajectory's own least-squares scale is not the step scale once the turns are wrong
    assert abs(kitti_odometry_errors(gt, _scaled_steps_with_yaw_gain(gt, 1.18, 0.6), align="scale")["scale"] - 1 / 1.18) > 0.02


def test_frame_pair_errors_leave_out_pairs_that_do_not_move(gt09):
    still = np.repeat(gt09[:1], 5, axis=0)
    e = frame_pair_errors(still, still)
    assert e["pairs"] == 0 and e["step_scale"] is None and e["yaw_gain"] is None


def test_frame_pair_errors_need_equal_lengths(gt09):
    with pytest.raises(ValueError, match="same length"):
        frame_pair_errors(gt09[:10], gt09[:9])
