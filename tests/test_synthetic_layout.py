"""Specifications of the synthetic world's road layout: drives that turn like KITTI's, curves taken at a
comfortable lateral acceleration, and version-2 worlds described (and resumed) with the layout they were drawn with."""

from __future__ import annotations

import json

import numpy as np
import pytest

from roadsfm.data.synthetic.config import FRAME_RATE_HZ, LEGACY_LAYOUT, WorldConfig, preset
from roadsfm.data.synthetic.scene import make_road
from roadsfm.data.synthetic.trajectory import SPEED_CHANGE, curve_speed_limit
from roadsfm.data.synthetic.world import SequenceWorld
from roadsfm.evaluation.diagnose import frame_yaw_deg

# Seeds no config uses: the figures must hold for new roads.
SEEDS = (101, 5150)


def _training_drives(seed: int, **changes):
    cfg = preset("default").replace(seed=seed, width=16, height=16, **changes)  # size does not change a drive
    return cfg, [SequenceWorld(cfg, i, n) for i, n in enumerate(cfg.train_frames)]


@pytest.mark.parametrize("seed", SEEDS)
def test_the_default_worlds_training_drives_turn_like_kittis(seed):
    _, drives = _training_drives(seed)
    yaws = []
    for world in drives:
        yaws.append(frame_yaw_deg(world.trajectory.world_T_cam))  # the moving pairs, as for KITTI
    yaw = np.concatenate(yaws)
    # KITTI odometry GT 00-10: sd 1.0 deg, 27 % of moving pairs turn by more than 0.5 deg, 18 % by more than 1 deg
    assert yaw.std() >= 0.5
    assert (np.abs(yaw) > 0.5).mean() >= 0.25 and (np.abs(yaw) > 1.0).mean() >= 0.08
    assert sum(y.std() < 0.05 for y in yaws) <= 2  # version 2 had six straight drives of ten


def test_the_legacy_layout_turns_less_than_the_default():
    def yaw_sd(**changes):
        _, drives = _training_drives(SEEDS[0], **changes)
        return np.concatenate([frame_yaw_deg(w.trajectory.world_T_cam, min_step_m=-1.0) for w in drives]).std()

    assert yaw_sd(**LEGACY_LAYOUT) < 0.7 * yaw_sd()


@pytest.mark.parametrize("seed", SEEDS)
def test_curves_are_taken_within_the_lateral_acceleration_and_speed_changes_stay_gentle(seed):
    cfg, drives = _training_drives(seed)
    for world in drives:
        T = world.trajectory.world_T_cam
        step = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)  # m/frame
        v = step * FRAME_RATE_HZ
        yaw_rate = np.radians(np.abs(frame_yaw_deg(T, min_step_m=-1.0))) * FRAME_RATE_HZ  # every pair
        # v^2 k = v * yaw rate; 10 % for the chord against the arc and the lane's own offset
        assert np.max(v * yaw_rate) <= 1.1 * cfg.max_lateral_accel
        assert np.max(np.abs(np.diff(step))) <= SPEED_CHANGE + 1e-3


def test_curve_speed_limit_only_slows_and_leaves_a_straight_road_alone():
    rng = np.random.default_rng(3)
    straight = make_road(rng, 300.0, straight_length_m=(2000.0, 2000.0))
    step = np.concatenate([[0.0], np.full(50, 1.5)])
    np.testing.assert_array_equal(curve_speed_limit(straight, step, 3.0), step)
    curvy = make_road(np.random.default_rng(3), 300.0, straight_length_m=(1.0, 1.0), curve_radius_m=(20.0, 20.0),
                      start_in_curve=1.0)
    slowed = curve_speed_limit(curvy, step, 3.0)
    assert slowed[0] == 0.0 and np.all(slowed <= step)
    assert slowed[10] == pytest.approx(np.sqrt(3.0 * 20.0) / FRAME_RATE_HZ, rel=0.1)  # sqrt(a R): 7.7 m/s on a 20 m arc


def test_a_version_2_config_reads_with_the_layout_it_was_drawn_with():
    values = WorldConfig().to_dict()
    for key in LEGACY_LAYOUT:
        values.pop(key)
    config = WorldConfig.from_dict(values)
    assert {key: getattr(config, key) for key in LEGACY_LAYOUT} == LEGACY_LAYOUT
    assert WorldConfig.from_dict(WorldConfig().to_dict()) == WorldConfig()  # a version-3 config reads as written


def test_the_legacy_layout_draws_version_2s_roads_and_drives():
    # numbers of generator version 2 (commit f69d3aa): the tiny preset's first drive, and a road of its rng stream
    road = make_road(np.random.default_rng([7, 0, 0xD15C]), 200.0)
    np.testing.assert_allclose(road.length, [82.8959, 163.8297, 114.5207, 81.01], atol=1e-4)
    np.testing.assert_allclose(road.curvature, [0.0, -0.007788, 0.0, 0.011036], atol=1e-6)
    trajectory = SequenceWorld(preset("tiny"), 0, 12).trajectory
    np.testing.assert_allclose(trajectory.world_T_cam[-1, :3, 3], [42.56208, 5.747894, 1.643143], atol=1e-6)
    np.testing.assert_allclose(trajectory.normal[-1], [0.02834726, -0.99949991, -0.01401331], atol=1e-8)


@pytest.mark.parametrize(
    ("field", "value"),
    [("curve_radius_m", (5.0, 50.0)), ("straight_length_m", (80.0, 20.0)), ("curve_angle_deg", (10.0, 200.0)),
     ("start_in_curve", 1.5), ("max_lateral_accel", -1.0), ("curve_radius_m", (20.0, float("inf")))],
)
def test_layout_options_out_of_range_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        WorldConfig(**{field: value})


def test_world_json_records_the_road_layout(tiny_world):
    config = json.loads((tiny_world / "world.json").read_text())["config"]  # the tiny preset keeps version 2's layout
    assert config["curve_radius_m"] == list(LEGACY_LAYOUT["curve_radius_m"]) and config["max_lateral_accel"] is None
    assert WorldConfig.from_dict(config) == preset("tiny")
    assert WorldConfig().to_dict()["curve_radius_m"] == [15.0, 80.0] and "start_in_curve" in config
