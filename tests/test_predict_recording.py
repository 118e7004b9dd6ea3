"""predict.py's Rerun recording (rerun.enabled=true), read back with Rerun's own reader, on real KITTI frames."""

from __future__ import annotations

import io
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from train_helpers import interrupt_predict_at_frame, run_predict

from roadsfm.data.io import read_image
from roadsfm.data.kitti.calib import read_odometry_calib
from roadsfm.evaluation.odometry import read_pose_file
from roadsfm.recording import CAMERA, DEPTH, PINHOLE, RGB, TRAJECTORY, trajectory_points

ODOMETRY_07 = Path(__file__).parent / "fixtures" / "kitti_20" / "odometry" / "sequences" / "07"
NATIVE_07 = (370, 1226)  # (H, W)
FRAMES = [0, 5, 10, 15]  # stride=5 over the 20 frames


def read_recording(path: Path) -> dict[str, dict[str, list]]:
    """Every entity's columns (component and timeline) as Python lists, rows in frame order, via rerun.chunk;
    durations (the `time` timeline) in integer nanoseconds."""
    import pyarrow as pa
    from rerun.chunk import RrdReader

    tables: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name not in ("log_time", "rerun.controls.RowId"):
                column = batch.column(name)
                if pa.types.is_duration(column.type):
                    column = column.cast(pa.int64())
                tables[chunk.entity_path][name].extend(column.to_pylist())
    for table in tables.values():
        if "frame" in table:
            order = np.argsort(table["frame"], kind="stable")
            for name in table:
                table[name] = [table[name][i] for i in order]
    return tables


def column_major(values) -> np.ndarray:
    """A Rerun Mat3x3 (9 numbers, column-major) as a (3, 3) array."""
    return np.asarray(values, dtype=np.float64).reshape(3, 3).T


@pytest.fixture(scope="module")
def recorded(trained_checkpoint, tmp_path_factory):
    pytest.importorskip("rerun")
    out = tmp_path_factory.mktemp("predict_rerun")
    summary = run_predict(trained_checkpoint, ODOMETRY_07, out, "rerun.enabled=true", "stride=5")
    return out, summary, read_recording(out / "recording.rrd")


def test_recording_holds_one_row_per_frame_of_each_entity_on_the_frame_and_time_timelines(recorded):
    out, summary, tables = recorded
    assert summary["frames"] == 4 and "recording.rrd" in summary["outputs"]
    for entity in (CAMERA, PINHOLE, RGB, DEPTH, TRAJECTORY):
        assert tables[f"/{entity}"]["frame"] == FRAMES  # input indices, not output counts
    times = np.loadtxt(ODOMETRY_07 / "times.txt")[FRAMES]
    logged = np.array(tables[f"/{CAMERA}"]["time"]) / 1e9  # the sequence's times.txt, seconds
    assert logged == pytest.approx(times, abs=1e-6) and logged[1] == pytest.approx(0.5194, abs=1e-3)
    assert tables["/world"]["ViewCoordinates:xyz"] == [[[3, 2, 5]]]  # RDF: x right, y down, z forward
    assert not [p for p in out.rglob(".*")]  # the temporary .rrd was renamed


def test_logged_poses_are_the_poses_kitti_lines_and_the_trajectory_runs_through_their_centres(recorded):
    out, _, tables = recorded
    poses, _, _ = read_pose_file(out / "poses_kitti.txt")
    camera = tables[f"/{CAMERA}"]
    for i, pose in enumerate(poses):
        assert np.allclose(column_major(camera["Transform3D:mat3x3"][i][0]), pose[:3, :3], atol=1e-6)
        assert np.allclose(camera["Transform3D:translation"][i][0], pose[:3, 3], atol=1e-6)
        strip = np.asarray(tables[f"/{TRAJECTORY}"]["LineStrips3D:strips"][i][0])
        assert strip.shape == (i + 1, 3) and np.allclose(strip, poses[: i + 1, :3, 3], atol=1e-6)  # the trajectory so far
    assert np.abs(poses[-1, :3, 3]).max() > 0  # the model moved: the checks above are not all zeros


def test_pinhole_and_images_are_at_the_native_resolution_with_the_sequences_calibration(recorded):
    out, _, tables = recorded
    pinhole = tables[f"/{PINHOLE}"]
    K = read_odometry_calib(ODOMETRY_07 / "calib.txt").K(0)
    for i, index in enumerate(FRAMES):
        assert np.allclose(column_major(pinhole["Pinhole:image_from_camera"][i][0]), K, rtol=1e-6)
        assert pinhole["Pinhole:resolution"][i] == [[NATIVE_07[1], NATIVE_07[0]]]
        depth_png = bytes(tables[f"/{DEPTH}"]["EncodedDepthImage:blob"][i][0])
        assert depth_png == (out / "depth" / f"{index:06d}.png").read_bytes()  # the KITTI depth PNG itself
        assert tables[f"/{DEPTH}"]["EncodedDepthImage:meter"][i] == [256.0]
        rgb = np.asarray(Image.open(io.BytesIO(bytes(tables[f"/{RGB}"]["EncodedImage:blob"][i][0]))).convert("RGB"))
        expected = read_image(ODOMETRY_07 / "image_0" / f"{index:06d}.jpg")
        assert rgb.shape == (*NATIVE_07, 3) and np.abs(rgb.astype(int) - expected).mean() < 2.0  # JPEG, quality 90


def test_a_long_trajectory_is_thinned_to_every_power_of_two_th_centre_and_the_latest():
    centres = np.arange(3 * 2500, dtype=np.float32).reshape(-1, 3)
    assert np.array_equal(trajectory_points(centres[:1000]), centres[:1000])  # up to 1000: all of them
    thinned = trajectory_points(centres[:2500])
    assert len(thinned) == 626 and np.array_equal(thinned[:-1], centres[:2500:4])  # (2500 - 1) / 999 -> every 4th
    assert np.array_equal(thinned[-1], centres[2499])  # and the latest
    assert np.array_equal(trajectory_points(centres[:2001]), trajectory_points(centres[:2500])[:501])  # stable as it grows


def test_recording_without_the_rerun_sdk_fails_before_anything_runs(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)  # `import rerun` now raises ImportError
    out = tmp_path / "out"
    # a checkpoint that does not exist: the error comes before the model would be loaded
    with pytest.raises(ImportError, match=r"rerun.enabled=true .* pip install 'roadsfm\[viz\]' \(rerun-sdk==0.41.0\)"):
        run_predict(tmp_path / "missing.ckpt", ODOMETRY_07, out, "rerun.enabled=true", run_dir=tmp_path / "run")
    assert not out.exists()


def test_an_interrupted_recording_leaves_no_rrd(trained_checkpoint, tmp_path, monkeypatch):
    pytest.importorskip("rerun")
    interrupt_predict_at_frame(monkeypatch, 2)
    with pytest.raises(KeyboardInterrupt):
        run_predict(trained_checkpoint, ODOMETRY_07, tmp_path, "rerun.enabled=true", "max_frames=3")
    assert sorted(p.name for p in (tmp_path / "depth").iterdir()) == ["000000.png", "000001.png"]
    assert not (tmp_path / "recording.rrd").exists() and not [p for p in tmp_path.rglob(".*")]
