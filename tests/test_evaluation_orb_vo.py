"""ORB-VO on real KITTI frames (sequence 06, 8 frames, GT poses) and its handling of featureless frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from roadsfm.data.io import read_image
from roadsfm.data.kitti.calib import read_odometry_calib
from roadsfm.evaluation.baselines import OrbVisualOdometry
from roadsfm.evaluation.odometry import read_pose_file
from roadsfm.geometry import rotation_angle

SEQ06 = Path(__file__).parent / "fixtures" / "kitti_odometry" / "sequences" / "06"


@pytest.fixture(scope="module")
def seq06():
    images = [read_image(p) for p in sorted((SEQ06 / "image_0").glob("*.png"))]
    K = read_odometry_calib(SEQ06 / "calib.txt").K(0)
    gt = read_pose_file(SEQ06 / "poses_first8.txt")[0]
    return images, K, gt


@pytest.fixture(scope="module")
def vo06(seq06):
    images, K, _ = seq06
    return OrbVisualOdometry(K).run(images)


def _steps(poses):
    return np.linalg.inv(poses[:-1]) @ poses[1:]  # T_{t->t-1} of each step


def test_orb_vo_step_rotations_match_gt_on_real_frames(seq06, vo06):
    _, _, gt = seq06
    errors = np.degrees(rotation_angle((np.linalg.inv(_steps(vo06.poses)) @ _steps(gt))[:, :3, :3]))
    assert vo06.poses.shape == (8, 4, 4) and vo06.repeated == 0
    assert np.median(errors) < 0.4


def test_orb_vo_step_directions_match_gt_on_real_frames(seq06, vo06):
    _, _, gt = seq06
    est, ref = _steps(vo06.poses)[:, :3, 3], _steps(gt)[:, :3, 3]
    cos = np.sum(est * ref, axis=1) / np.linalg.norm(est, axis=1) / np.linalg.norm(ref, axis=1)
    assert np.median(np.degrees(np.arccos(np.clip(cos, -1, 1)))) < 10.0


def test_orb_vo_steps_have_unit_translation(vo06):
    assert np.linalg.norm(_steps(vo06.poses)[:, :3, 3], axis=1) == pytest.approx(np.ones(7))


def test_featureless_frame_repeats_the_last_motion_and_is_counted(seq06):
    images, K, _ = seq06
    frames = images[:3] + [np.zeros_like(images[0])] + images[3:5]
    result = OrbVisualOdometry(K).run(frames)
    steps = _steps(result.poses)
    # steps 2 (into the black frame) and 3 (out of it) have no matches
    assert result.repeated == 2
    assert np.allclose(steps[2], steps[1]) and np.allclose(steps[3], steps[1])


def test_a_failing_essential_matrix_solver_repeats_the_last_motion(seq06, monkeypatch):
    import cv2

    images, K, _ = seq06
    real = cv2.findEssentialMat
    calls = {"n": 0}

    def flaky(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 3:  # OpenCV's five-point solver asserts on degenerate samples
            raise cv2.error("solvePoly: degenerate")
        return real(*args, **kwargs)

    monkeypatch.setattr(cv2, "findEssentialMat", flaky)
    result = OrbVisualOdometry(K).run(images[:5])
    steps = _steps(result.poses)
    assert result.repeated >= 1 and len(result.poses) == 5
    assert np.allclose(steps[2], steps[1])
