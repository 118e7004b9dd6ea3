"""Generation behaviour of the synthetic world: determinism, atomic writes, the ensure_world cache, the CLI, presets."""

from __future__ import annotations

import hashlib
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from roadsfm.data.synthetic import WorldConfig, add_splits, ensure_world, generate_world, is_complete, preset, rendered_splits, world_path
from roadsfm.data.synthetic.trajectory import speed_profile

MICRO = WorldConfig(name="micro", width=64, height=32, train_frames=(3,), val_frames=(), test_frames=(4,), seed=3,
                    lidar_azimuth_step_deg=1.0)


def tree_digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha1(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_config_and_seed_give_byte_identical_worlds_with_any_number_of_workers(tmp_path):
    a = tree_digest(generate_world(tmp_path / "a", MICRO, progress=False))
    b = tree_digest(generate_world(tmp_path / "b", MICRO, progress=False))
    c = tree_digest(generate_world(tmp_path / "c", MICRO.replace(workers=2), progress=False))
    assert len(a) > 40 and a == b == c


def test_another_seed_gives_another_world(tmp_path):
    a = generate_world(tmp_path / "a", MICRO, progress=False)
    b = generate_world(tmp_path / "b", MICRO.replace(seed=4), progress=False)
    img = "odometry/sequences/00/image_2/000000.png"
    assert (a / img).read_bytes() != (b / img).read_bytes()


def test_generate_world_leaves_no_temporary_folder_and_writes_the_marker(tmp_path):
    out = generate_world(tmp_path / "w", MICRO, progress=False)
    assert is_complete(out) and (out / "world.json").is_file()
    assert [p.name for p in tmp_path.iterdir()] == ["w"]


def test_ensure_world_does_not_regenerate_a_complete_world(tmp_path):
    path = ensure_world(tmp_path, MICRO)
    assert path == world_path(tmp_path, MICRO) and path.name == f"micro-{MICRO.short_hash()}"
    stamp = (path / "world.json").stat().st_mtime_ns
    assert ensure_world(tmp_path, MICRO) == path
    assert (path / "world.json").stat().st_mtime_ns == stamp


def test_ensure_world_regenerates_an_incomplete_world(tmp_path):
    path = ensure_world(tmp_path, MICRO)
    (path / "COMPLETE").unlink()
    (path / "odometry" / "sequences" / "00" / "image_2" / "000001.png").unlink()  # as if killed mid-way
    ensure_world(tmp_path, MICRO)
    assert is_complete(path) and (path / "odometry" / "sequences" / "00" / "image_2" / "000001.png").is_file()


def test_ensure_world_renders_a_cached_world_of_an_older_generator_anew(tmp_path):
    import json

    from roadsfm.data.synthetic.config import GENERATOR_VERSION

    path = ensure_world(tmp_path, MICRO)
    current = tree_digest(path)
    meta = json.loads((path / "world.json").read_text())
    meta["generator_version"] = GENERATOR_VERSION - 1  # as the cache of the version before vehicle masks left it
    (path / "world.json").write_text(json.dumps(meta))
    for mask in (path / "odometry" / "sequences" / "00" / "vehicle_2").iterdir():
        mask.unlink()
    assert ensure_world(tmp_path, MICRO) == path
    assert tree_digest(path) == current  # the same frames, with what this version writes beside them


def test_ensure_world_refuses_a_cached_world_of_a_newer_generator_and_leaves_it(tmp_path):
    import json

    from roadsfm.data.io import DatasetError
    from roadsfm.data.synthetic.config import GENERATOR_VERSION

    path = ensure_world(tmp_path, MICRO)
    meta = json.loads((path / "world.json").read_text())
    meta["generator_version"] = GENERATOR_VERSION + 1  # another roadsfm's cache
    (path / "world.json").write_text(json.dumps(meta))
    (path / "COMPLETE").unlink()  # and incomplete: without the check it would be rendered over
    before = tree_digest(path)
    with pytest.raises(DatasetError, match=rf"world.json was written by a newer world generator \(version {GENERATOR_VERSION + 1}"):
        ensure_world(tmp_path, MICRO)
    assert tree_digest(path) == before


@pytest.mark.parametrize("version", ["4", 0, True, 2.5])
def test_a_generator_version_that_is_not_an_integer_from_1_names_the_file(tmp_path, version):
    import json

    from roadsfm.data.io import DatasetError
    from roadsfm.data.synthetic.writer import world_version

    (tmp_path / "world.json").write_text(json.dumps({"generator_version": version}))
    with pytest.raises(DatasetError, match=r"world.json: generator_version must be an integer >= 1"):
        world_version(tmp_path)
    assert world_version(tmp_path / "nothing") == 0


# train, val and test on three sequences of their own (MICRO's val reuses its test sequence)
SPLIT3 = MICRO.replace(train_frames=(3,), val_frames=(3,), test_frames=(4,))


def test_a_world_rendered_split_by_split_is_byte_identical_to_one_rendered_whole(tmp_path):
    whole = tree_digest(generate_world(tmp_path / "whole", SPLIT3, progress=False))
    part = generate_world(tmp_path / "part", SPLIT3, progress=False, splits=("train", "val"))
    assert rendered_splits(part) == ("train", "val") and is_complete(part, ("train", "val")) and not is_complete(part)
    assert not (part / "odometry" / "sequences" / "02").exists()
    assert not (part / "splits" / "synthetic_odom" / "test_files.txt").exists()
    train_image = part / "odometry" / "sequences" / "00" / "image_2" / "000001.png"
    stamp = train_image.stat().st_mtime_ns
    add_splits(part, SPLIT3, ("test",), progress=False)
    assert train_image.stat().st_mtime_ns == stamp  # what was there is not rendered again
    assert is_complete(part) and not list(part.glob(".add-*"))
    assert tree_digest(part) == whole


def test_ensure_world_renders_only_the_splits_asked_for_and_adds_the_rest_later(tmp_path):
    path = ensure_world(tmp_path, SPLIT3, progress=False, splits=("train", "val"))
    assert rendered_splits(path) == ("train", "val")
    assert ensure_world(tmp_path, SPLIT3, progress=False, splits="val") == path and rendered_splits(path) == ("train", "val")
    ensure_world(tmp_path, SPLIT3, progress=False, splits=("test",))
    assert rendered_splits(path) == ("train", "val", "test")
    assert (path / "odometry" / "sequences" / "02" / "image_2" / "000003.png").is_file()
    with pytest.raises(ValueError, match="splits must be among"):
        ensure_world(tmp_path, SPLIT3, splits=("training",))


def test_an_interrupted_add_splits_leaves_the_world_as_it_was(tmp_path, monkeypatch):
    from roadsfm.data.synthetic import writer

    path = generate_world(tmp_path / "w", SPLIT3, progress=False, splits=("train", "val"))
    before = tree_digest(path)

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(writer, "_render_all", killed)
    with pytest.raises(KeyboardInterrupt):
        add_splits(path, SPLIT3, ("test",), progress=False)
    assert tree_digest(path) == before and not list(path.glob(".add-*"))
    monkeypatch.undo()
    add_splits(path, SPLIT3, ("test",), progress=False)
    assert is_complete(path)


def test_add_splits_refuses_a_folder_that_is_not_that_world(tmp_path):
    path = generate_world(tmp_path / "w", SPLIT3, progress=False, splits=("train",))
    with pytest.raises(ValueError, match="config hash"):
        add_splits(path, SPLIT3.replace(seed=9), ("test",), progress=False)
    with pytest.raises(ValueError, match="not a complete synthetic world"):
        add_splits(tmp_path / "nothing", SPLIT3, ("test",), progress=False)


def test_ensure_world_from_two_concurrent_callers_generates_once(tmp_path, monkeypatch):
    import roadsfm.data.synthetic.writer as writer

    calls = []
    real = writer.generate_world

    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(writer, "generate_world", counting)
    results = []
    threads = [threading.Thread(target=lambda: results.append(ensure_world(tmp_path, MICRO, progress=False))) for _ in range(2)]
    [t.start() for t in threads]
    [t.join() for t in threads]
    assert len(calls) == 1 and len(set(results)) == 1 and is_complete(results[0])


def test_config_hash_changes_with_content_but_not_with_threads():
    assert MICRO.short_hash() == MICRO.replace(threads=2).short_hash()
    assert MICRO.short_hash() != MICRO.replace(camera_height=1.5).short_hash()
    assert len(MICRO.short_hash()) == 8


def test_cli_writes_a_world_with_the_requested_size(tmp_path):
    out = tmp_path / "cli"
    cmd = [sys.executable, "-m", "roadsfm.data.synthetic", "--out", str(out), "--sequences", "1", "--frames", "3",
           "--width", "48", "--height", "24", "--seed", "1", "--camera-height", "1.5", "--no-lidar", "--quiet"]
    subprocess.run(cmd, check=True, capture_output=True, timeout=120)
    import cv2

    img = cv2.imread(str(out / "odometry" / "sequences" / "00" / "image_2" / "000002.png"))
    assert img.shape == (24, 48, 3)
    h = np.loadtxt(out / "odometry" / "sequences" / "00" / "planes_2.txt")[:, 3]
    assert np.all(np.abs(h - 1.5) < 0.06)
    assert not (out / "raw" / "2011_01_01" / "2011_01_01_drive_0001_sync" / "velodyne_points").exists()


@pytest.mark.parametrize("args, name", [(["--width", "8"], "--width"), (["--frames", "2"], "--frames"),
                                        (["--camera-height", "0"], "--camera-height"), (["--supersample", "9"], "--supersample")])
def test_cli_bad_arguments_name_the_argument(tmp_path, args, name):
    cmd = [sys.executable, "-m", "roadsfm.data.synthetic", "--out", str(tmp_path / "x"), "--quiet", *args]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and name in r.stderr
    assert not (tmp_path / "x").exists()


def test_speed_profile_is_kitti_like_with_stops():
    step = speed_profile(np.random.default_rng(0), 5000, 0.3, 1.5, stops_per_km=2.0)
    assert step.max() <= 1.5 and step.min() >= 0.0
    stopped = step == 0.0
    assert stopped[1:].sum() >= 5  # at least one stop of 5+ frames
    ramping = (step > 0) & (step < 0.3)
    assert ramping.mean() < 0.05  # below 0.3 m/frame only while braking or pulling away
    assert 0.6 < step[step > 0].mean() < 1.2


def test_default_preset_has_a_test_sequence_longer_than_800_m():
    cfg = preset("default")
    assert (cfg.width, cfg.height) == (640, 192) and len(cfg.train_frames) >= 3 and cfg.val_frames
    from roadsfm.data.synthetic.world import SequenceWorld

    lengths = []
    for seq in cfg.split_sequences()["test"]:
        # image size does not change the drive: build the sequence small, without rendering
        traj = SequenceWorld(cfg.replace(width=16, height=16), seq, cfg.all_frames[seq]).trajectory
        lengths.append(np.linalg.norm(np.diff(traj.world_T_cam[:, :3, 3], axis=0), axis=1).sum())
    assert max(lengths) > 800.0


def test_tiny_preset_is_small():
    cfg = preset("tiny")
    assert cfg.width * cfg.height <= 160 * 64 and sum(cfg.all_frames) <= 60


def test_lidar_scans_are_written_for_the_configured_splits_only(tmp_path):
    out = generate_world(tmp_path / "w", MICRO, progress=False)  # lidar_splits: val and test (test reused as val)
    drives = out / "raw" / "2011_01_01"
    assert not (drives / "2011_01_01_drive_0001_sync" / "velodyne_points").exists()  # train
    scans = sorted((drives / "2011_01_01_drive_0002_sync" / "velodyne_points" / "data").glob("*.bin"))
    assert len(scans) == 4
    pts = np.fromfile(scans[0], dtype=np.float32).reshape(-1, 4)
    # 64 beams at 1 deg azimuth steps: at most 64 x 360 returns, most of them (no sky below the horizon)
    assert 0.5 * 64 * 360 < len(pts) <= 64 * 360
