"""Specifications of the synthetic world's road plane in the camera frame: KITTI-like mounting and body motion."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from roadsfm.data.datamodule import SyntheticDataModule, check_generator_version
from roadsfm.data.io import DatasetError
from roadsfm.data.synthetic.config import GENERATOR_VERSION, WorldConfig, preset
from roadsfm.data.synthetic.trajectory import body_tilts_deg
from roadsfm.data.synthetic.world import SequenceWorld
from roadsfm.evaluation.diagnose import plane_statistics, world_normals
from roadsfm.evaluation.ground import normal_tilts_deg

# Seeds no config uses: the figures must hold for new roads under the same car.
SEEDS = (101, 5150)


def _plane_stats(**changes) -> dict:
    """The GT planes of the default preset's trajectories (no rendering) against the calibrated prior."""
    seed = changes.pop("seed")
    if changes:  # plane-model changes: through the config, as the CLI flags go
        cfg = preset("default").replace(seed=seed, width=16, height=16, **changes)
        normals = [SequenceWorld(cfg, i, n).trajectory.normal for i, n in enumerate(cfg.all_frames)]
    else:
        normals = world_normals(preset_name="default", seed=seed)
    return plane_statistics(normals)


@pytest.mark.parametrize("seed", SEEDS)
def test_default_world_with_any_seed_has_a_kitti_like_plane_that_the_nominal_calibration_misses(seed):
    stats = _plane_stats(seed=seed)
    assert 0.8 <= stats["prior_mean_error_deg"] <= 2.0  # the calibrated prior (0, -1, 0) is about 1 deg off, as on KITTI
    assert abs(stats["roll_mean_deg"]) >= 0.4 and stats["roll_sd_per_sequence"]["median_deg"] >= 0.3
    assert 0.4 <= stats["pitch_sd_per_sequence"]["median_deg"] <= 1.6  # KITTI GT 00-10: 0.23-1.64 deg, median 0.95


def test_the_mounting_is_the_cars_not_the_seeds():
    a = _plane_stats(seed=SEEDS[0])
    b = _plane_stats(seed=SEEDS[1])
    assert a["roll_mean_deg"] == pytest.approx(b["roll_mean_deg"], abs=0.15)
    level = _plane_stats(seed=SEEDS[0], mount_roll_deg=0.0, mount_pitch_deg=0.0)
    assert a["roll_mean_deg"] - level["roll_mean_deg"] == pytest.approx(0.87, abs=2e-3)  # rounded to 3 decimals


def test_mounting_pitch_and_roll_are_the_mean_tilts_of_the_gt_normal():
    cfg = preset("tiny").replace(mount_pitch_deg=2.0, mount_roll_deg=-1.5, pitch_amplitude_deg=0.0, roll_amplitude_deg=0.0,
                                 pitch_per_accel_deg=0.0, roll_per_lateral_accel_deg=0.0)
    normal = SequenceWorld(cfg, 0, 12).trajectory.normal
    pitch, roll = normal_tilts_deg(normal)
    np.testing.assert_allclose(roll, -1.5, atol=1e-9)
    # pitch atan2(N_z, -N_y) is the camera's pitch up to 1 / cos(roll): 2.0007 deg at 1.5 deg of roll
    np.testing.assert_allclose(pitch, np.degrees(np.arctan(np.tan(np.radians(2.0)) / np.cos(np.radians(1.5)))), atol=1e-9)


def test_braking_pitches_the_nose_down_and_a_left_turn_rolls_the_body_right():
    cfg = WorldConfig(pitch_amplitude_deg=0.0, roll_amplitude_deg=0.0, mount_pitch_deg=0.0, mount_roll_deg=0.0)
    rng = np.random.default_rng(0)
    braking = np.concatenate([[0.0], np.linspace(1.0, 0.6, 11)])  # m/frame, slowing by 4 m/s^2
    pitch, roll = body_tilts_deg(rng, braking, np.zeros(12), cfg)
    assert np.all(pitch[2:-2] == pytest.approx(-4.0 * cfg.pitch_per_accel_deg))  # normal tilts back: nose down
    left = np.full(12, 1.0 / 50.0)  # a 50 m radius at 10 m/s: 2 m/s^2 to the left
    pitch, roll = body_tilts_deg(rng, np.full(12, 1.0), left, cfg)
    assert np.all(roll == pytest.approx(-2.0 * cfg.roll_per_lateral_accel_deg))
    assert np.all(pitch == pytest.approx(0.0))


def test_world_json_records_the_generator_version_and_the_plane_model(tiny_world):
    meta = json.loads((tiny_world / "world.json").read_text())
    assert meta["generator_version"] == GENERATOR_VERSION
    assert meta["config"]["mount_roll_deg"] == pytest.approx(0.87)
    assert {"mount_pitch_deg", "pitch_amplitude_deg", "roll_per_lateral_accel_deg"} <= set(meta["config"])


def _fake_world(path, version):
    (path / "odometry" / "sequences").mkdir(parents=True)
    meta = {"name": "x"} if version is None else {"name": "x", "generator_version": version}
    (path / "world.json").write_text(json.dumps(meta))
    return path


def test_a_world_of_the_previous_generator_is_read_as_before(tmp_path):
    assert check_generator_version(_fake_world(tmp_path / "old", None)) == 1


def test_a_world_from_a_newer_generator_is_refused_with_a_message_to_regenerate(tmp_path):
    world = _fake_world(tmp_path / "new", GENERATOR_VERSION + 1)
    with pytest.raises(DatasetError, match=r"newer world generator .*regenerate"):
        SyntheticDataModule(root=world, generate=False).resolve_world()


@pytest.mark.parametrize(
    ("field", "value"),
    [("mount_roll_deg", 12.0), ("mount_pitch_deg", float("nan")), ("pitch_amplitude_deg", -0.1),
     ("roll_per_lateral_accel_deg", 3.0)],
)
def test_plane_options_out_of_range_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        WorldConfig(**{field: value})


def test_a_heave_that_would_put_the_camera_under_the_road_is_refused():
    with pytest.raises(ValueError, match="height_amplitude_m.*camera within 0.3 m of the road"):
        WorldConfig(camera_height=1.0, height_amplitude_m=0.5)


@pytest.mark.parametrize(("args", "flag"), [(["--mount-roll-deg", "15"], "--mount-roll-deg"),
                                            (["--height-amplitude-m", "2"], "--height-amplitude-m"),
                                            (["--curve-radius-m", "5", "50"], "--curve-radius-m"),
                                            (["--start-in-curve", "2"], "--start-in-curve")])
def test_cli_plane_and_layout_flags_out_of_range_name_the_flag(tmp_path, args, flag):
    cmd = [sys.executable, "-m", "roadsfm.data.synthetic", "--out", str(tmp_path / "x"), "--quiet", *args]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and flag in r.stderr
    assert not (tmp_path / "x").exists()


def test_diagnose_world_reads_a_written_worlds_planes(tiny_world, capsys):
    from roadsfm.evaluation.diagnose import main

    assert main(["world", str(tiny_world)]) == 0
    printed = json.loads(capsys.readouterr().out)
    expected = plane_statistics(world_normals(tiny_world))
    assert printed == expected and printed["sequences"] == 4 and printed["prior_mean_error_deg"] > 0.5


def test_diagnose_world_names_a_folder_that_is_no_world(tmp_path, capsys):
    from roadsfm.evaluation.diagnose import main

    with pytest.raises(SystemExit):
        main(["world", str(tmp_path)])
    assert "planes_2.txt" in capsys.readouterr().err
