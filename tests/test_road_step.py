"""roadsfm.road_step: each pair's step length read off the road, on rendered road pairs of known motion."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from test_losses import H, ROAD_AXES, ROAD_HEIGHT, ROAD_MASK_DEPTH, ROAD_NORMAL, W, _camera, _pose, render_plane

from roadsfm.geometry import invert_intrinsics, plane_depth
from roadsfm.losses import scaled_height
from roadsfm.module import LossSettings
from roadsfm.road_step import INFERENCE_DOWNSAMPLE, MIN_ALONG_M, road_steps, sweep_settings

STEP_M = 1.3  # not on the 0.1 m grid, so the parabola's refinement is exercised
YAW_DEG = 0.5  # the car turns a little between the frames


def _drive(later: bool) -> dict:
    """A textured road seen from frame t and from a source STEP_M behind (earlier) or ahead of it (later)."""
    K = _camera()
    sign = 1.0 if later else -1.0
    world_T_s = _pose((math.radians(0.5), math.radians(YAW_DEG) * sign, 0.0), (0.0, 0.0, sign * STEP_M))
    eye = torch.eye(4, dtype=torch.float64)[None]
    target = render_plane(K, eye, ROAD_NORMAL, ROAD_HEIGHT, ROAD_AXES).float()
    source = render_plane(K, world_T_s, ROAD_NORMAL, ROAD_HEIGHT, ROAD_AXES).float()
    depth = plane_depth(invert_intrinsics(K), ROAD_NORMAL, ROAD_HEIGHT, (H, W))
    return dict(K=K.float(), target=target, source=source, s_T_t=torch.linalg.inv(world_T_s).float(),
                mask=(depth < ROAD_MASK_DEPTH).float(), normal=ROAD_NORMAL.float(), height=ROAD_HEIGHT.float(),
                before=not later)


def _steps(drive, s_T_t, mask=None):
    return road_steps(drive["target"], drive["source"], drive["K"], s_T_t, drive["normal"], drive["height"],
                      drive["mask"] if mask is None else mask, source_before_target=drive["before"], downsample=1)


def _scaled(s_T_t: torch.Tensor, factor: float) -> torch.Tensor:
    out = s_T_t.clone()
    out[:, :3, 3] *= factor
    return out


@pytest.mark.parametrize("later", [False, True])
@pytest.mark.parametrize("factor", [1.35, 0.7])
def test_a_step_of_the_wrong_length_gets_the_driven_length_and_keeps_its_direction_and_rotation(later, factor):
    drive = _drive(later)
    wrong = _scaled(drive["s_T_t"], factor)
    steps = _steps(drive, wrong)
    assert bool(steps.used.all())
    length = float(steps.s_T_t[0, :3, 3].norm())
    assert abs(length - STEP_M) < 0.03  # from 0.91 or 1.76 m to within 3 cm of the drive
    assert float(steps.along) == pytest.approx(factor * STEP_M, rel=1e-3)  # the Pose-CNN's step along the road
    direction = steps.s_T_t[0, :3, 3] / length
    assert torch.allclose(direction, wrong[0, :3, 3] / wrong[0, :3, 3].norm(), atol=1e-6)
    assert torch.equal(steps.s_T_t[:, :3, :3], wrong[:, :3, :3])
    assert torch.equal(steps.s_T_t[:, 3], wrong[:, 3])


def test_a_frame_without_road_keeps_the_pose_cnns_step():
    drive = _drive(later=False)
    wrong = _scaled(drive["s_T_t"], 1.35)
    steps = _steps(drive, wrong, mask=torch.zeros_like(drive["mask"]))
    assert not bool(steps.used.any())
    assert torch.equal(steps.s_T_t, wrong)


def test_a_car_standing_still_keeps_its_step():
    drive = _drive(later=False)
    still = _scaled(drive["s_T_t"], 0.5 * MIN_ALONG_M / STEP_M)  # 2.5 cm along the road: no length to scale
    steps = _steps(drive, still)
    assert not bool(steps.used.any())
    assert torch.equal(steps.s_T_t, still)


def test_pairs_of_a_batch_are_read_apart():
    drive = _drive(later=False)
    batch = {k: (torch.cat([v, v]) if torch.is_tensor(v) else v) for k, v in drive.items()}
    wrong = torch.cat([_scaled(drive["s_T_t"], 1.35), _scaled(drive["s_T_t"], 0.7)])
    mask = torch.cat([drive["mask"], torch.zeros_like(drive["mask"])])
    steps = _steps(batch, wrong, mask=mask)
    assert steps.used.tolist() == [True, False]
    assert abs(float(steps.s_T_t[0, :3, 3].norm()) - STEP_M) < 0.03
    assert torch.equal(steps.s_T_t[1], wrong[1])


def test_road_steps_refuse_a_transform_that_is_not_a_batch_of_4x4():
    drive = _drive(later=False)
    with pytest.raises(ValueError, match="s_T_t must have shape"):
        _steps(drive, drive["s_T_t"][:, :3])


def test_the_road_step_takes_the_metric_height_so_a_scaled_plane_keeps_its_length():
    # L* fixes L / h: given the network's h_t = 0.8 h_c, it is 0.8x the drive; given the scale step's s h_t = h_c,
    # it is the drive in metres, as the Pose-CNN's translation and s D are
    drive = _drive(later=False)
    wrong = _scaled(drive["s_T_t"], 1.35)
    network_h = drive["height"] * 0.8
    args = (drive["target"], drive["source"], drive["K"], wrong, drive["normal"])
    kw = dict(source_before_target=True, downsample=1)
    raw = road_steps(*args, network_h, drive["mask"], **kw)
    metric = road_steps(*args, scaled_height(network_h, float(drive["height"][0]), "height"), drive["mask"], **kw)
    assert float(raw.s_T_t[0, :3, 3].norm()) == pytest.approx(0.8 * STEP_M, abs=0.03)
    assert float(metric.s_T_t[0, :3, 3].norm()) == pytest.approx(STEP_M, abs=0.03)


def test_evaluation_reads_the_road_step_at_the_metric_height_whatever_the_ground_cnns(tiny_world, trained_checkpoint):
    # predict_sequence's road steps must not follow a drift of h_t (long44's 1.34 m gave steps 0.81x short)
    from roadsfm.data.kitti.odometry import KittiOdometryLayout
    from roadsfm.evaluation.runner import predict_sequence
    from roadsfm.inference import Predictor

    predictor = Predictor.from_checkpoint(trained_checkpoint)
    layout = KittiOdometryLayout(tiny_world / "odometry")
    seq = sorted(p.name for p in (tiny_world / "odometry" / "sequences").iterdir())[-1]
    frames = list(range(1, 8))
    # the two-step network barely moves: its pose is the drive's T_{t->t-1}, 1.3x too long, batch after batch
    poses = torch.as_tensor(layout.poses(seq, "l"), dtype=torch.float32)
    steps = [_scaled((torch.linalg.inv(poses[f - 1]) @ poses[f])[None], 1.3)[0] for f in frames]
    queue = []

    def pose(source, target):
        if not queue:
            queue.extend(steps)
        return torch.stack([queue.pop(0) for _ in range(target.shape[0])])

    predictor._run_pose = pose
    before = predict_sequence(predictor, layout, seq, frames, 4, progress=False, road_step=True)
    ground = predictor._run_ground
    predictor._run_ground = lambda image: (lambda n, h: (n, 0.8 * h))(*ground(image))
    after = predict_sequence(predictor, layout, seq, frames, 4, progress=False, road_step=True)
    assert np.allclose(after.heights, 0.8 * before.heights)
    assert bool(before.road_used.any()) and np.array_equal(before.road_used, after.road_used)
    # to float32 rounding through the sweep (2e-5 m at the working resolution; h_t's units would move them 0.3 m)
    assert np.allclose(after.road_rel_poses, before.road_rel_poses, atol=1e-4)
    assert np.allclose(after.rel_poses, before.rel_poses)


def test_sweep_settings_keep_the_models_grids_and_take_the_inference_resolution():
    settings = LossSettings.from_mapping({"step_sweep_resolution_m": 0.05, "step_sweep_downsample": 2})
    assert sweep_settings(settings)["downsample"] == 2  # E_t's own, for training
    grids = sweep_settings(settings, INFERENCE_DOWNSAMPLE)
    assert INFERENCE_DOWNSAMPLE == 1 and grids["downsample"] == 1 and grids["resolution_m"] == 0.05
    assert sweep_settings(None) == {} and sweep_settings(None, 3) == {"downsample": 3}
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="road step's downsample must be an integer >= 1"):
            sweep_settings(settings, bad)


def test_evaluation_scores_the_road_step_at_the_working_resolution(tiny_world, trained_checkpoint, monkeypatch):
    # E_t's training-time downsample (2) gave slow steps 1-11 % short with exact inputs; evaluation scores at 1
    import roadsfm.evaluation.runner as runner
    from roadsfm.data.kitti.odometry import KittiOdometryLayout
    from roadsfm.inference import Predictor

    seen, real = [], runner.road_steps

    def spy(*args, **kwargs):
        seen.append((kwargs["downsample"], kwargs["resolution_m"]))
        return real(*args, **kwargs)

    monkeypatch.setattr(runner, "road_steps", spy)
    predictor = Predictor.from_checkpoint(trained_checkpoint)
    layout = KittiOdometryLayout(tiny_world / "odometry")
    seq = sorted(p.name for p in (tiny_world / "odometry" / "sequences").iterdir())[-1]
    resolution = predictor.model.loss_settings.step_sweep_resolution_m
    runner.predict_sequence(predictor, layout, seq, [1, 2, 3, 4], 4, progress=False, road_step=True)
    runner.predict_sequence(predictor, layout, seq, [1, 2, 3, 4], 4, progress=False, road_step=True, road_step_downsample=2)
    assert seen == [(1, resolution), (2, resolution)]  # the resolution asked for, the model's own length grid
