"""predict.py through the real predict config on real KITTI frames: output conventions, the Python API, bad input.

The conventions are checked on 20-frame sequences (tests/fixtures/kitti_20: raw 2011_09_26 colour, odometry 07
grayscale); the bad-input cases on the byte-exact 3-frame drive (tests/fixtures/kitti)."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from PIL import Image
from train_helpers import interrupt_predict_at_frame, run_predict

from roadsfm.data.io import DatasetError, read_depth_png, read_image
from roadsfm.data.kitti.calib import read_cam_to_cam, read_odometry_calib
from roadsfm.evaluation.odometry import read_pose_file
from roadsfm.geometry import plane_homography
from roadsfm.geometry.bev import BevGrid
from roadsfm.inference import Predictor
from roadsfm.sources import open_source
from roadsfm.visualize import colorize

FIXTURES = Path(__file__).parent / "fixtures" / "kitti"
RAW_DRIVE = FIXTURES / "raw" / "2011_09_26" / "2011_09_26_drive_unknown_sync"
RAW_FRAMES = sorted((RAW_DRIVE / "image_02" / "data").glob("*.png"))
FIXTURES_20 = Path(__file__).parent / "fixtures" / "kitti_20"
RAW_DRIVE_20 = FIXTURES_20 / "raw" / "2011_09_26" / "2011_09_26_drive_unknown_sync"
RAW_FRAMES_20 = sorted((RAW_DRIVE_20 / "image_02" / "data").glob("*.jpg"))
ODOMETRY_07_20 = FIXTURES_20 / "odometry" / "sequences" / "07"
N = 20  # frames of each kitti_20 sequence
NATIVE = (375, 1242)  # the raw frames' size (H, W)


def raw_K() -> np.ndarray:
    P, _, _ = read_cam_to_cam(FIXTURES / "raw" / "2011_09_26" / "calib_cam_to_cam.txt", 2)
    return P[:, :3]


@pytest.fixture(scope="module")
def raw_run(trained_checkpoint, tmp_path_factory):
    """One run over the 20-frame raw drive folder with every optional output on."""
    assert len(RAW_FRAMES_20) == N
    out = tmp_path_factory.mktemp("predict_raw")
    summary = run_predict(trained_checkpoint, RAW_DRIVE_20, out, "video=true", "save_npy=true", "cloud.enabled=true")
    return out, summary


def test_depth_pngs_are_kitti_uint16_metres_at_the_native_resolution(raw_run):
    out, _ = raw_run
    names = sorted(p.name for p in (out / "depth").glob("*.png"))
    assert names == [f"{i:06d}.png" for i in range(N)]  # named by input index
    for name in names:
        png = np.asarray(Image.open(out / "depth" / name))
        assert png.dtype == np.uint16 and png.shape == NATIVE
        metres = np.load(out / "depth" / name.replace(".png", ".npy"))
        assert metres.dtype == np.float32 and metres.shape == NATIVE
        # 0.1..100 m times h_c / h_t is never 0 (invalid) nor beyond the format's 256 m
        assert png.min() > 0 and np.abs(read_depth_png(out / "depth" / name) - metres).max() <= 0.5 / 256 + 1e-6


def test_depth_colour_uses_one_fixed_metric_range_for_the_whole_run(raw_run):
    out, _ = raw_run
    for name in ("000000", "000019"):
        metres = np.load(out / "depth" / f"{name}.npy")
        colour = np.asarray(Image.open(out / "depth_color" / f"{name}.png").convert("RGB"))
        assert colour.shape == (*NATIVE, 3)
        assert np.array_equal(colour, colorize(1.0 / metres, "magma", vmin=1.0 / 80.0, vmax=1.0))  # conf default [1, 80] m


def test_kitti_poses_are_readable_by_the_project_pose_reader_and_start_at_the_identity(raw_run):
    out, _ = raw_run
    poses, frame_ids, indexed = read_pose_file(out / "poses_kitti.txt")
    assert poses.shape == (N, 4, 4) and not indexed and frame_ids.tolist() == list(range(N))
    assert np.allclose(poses[0], np.eye(4), atol=1e-9)
    tum = np.loadtxt(out / "poses_tum.txt")
    assert tum.shape == (N, 8)
    assert tum[:, 0] == pytest.approx(np.arange(N) / 10.0)  # no timestamps.txt in the fixture: index / 10 Hz
    assert np.allclose(tum[:, 1:4], poses[:, :3, 3], atol=1e-8)
    from scipy.spatial.transform import Rotation

    assert np.allclose(Rotation.from_quat(tum[:, 4:]).as_matrix(), poses[:, :3, :3], atol=1e-6)


def test_planes_and_homographies_follow_the_project_conventions(raw_run):
    out, _ = raw_run
    planes = np.loadtxt(out / "planes.txt")
    assert planes.shape == (N, 4)
    assert np.linalg.norm(planes[:, :3], axis=1) == pytest.approx(np.ones(N), abs=1e-6)
    assert (planes[:, 1] < -0.9).all() and ((planes[:, 3] > 1.0) & (planes[:, 3] < 2.5)).all()  # N up, h metres
    H = np.loadtxt(out / "homographies.txt").reshape(-1, 3, 3)
    assert H.shape == (N - 1, 3, 3)  # from the second frame on
    poses, _, _ = read_pose_file(out / "poses_kitti.txt")
    for t in range(1, N):
        prev_T_t = np.linalg.solve(poses[t - 1], poses[t])
        expected = plane_homography(torch.as_tensor(raw_K())[None], torch.as_tensor(prev_T_t)[None],
                                    torch.as_tensor(planes[t, :3])[None], torch.as_tensor(planes[t, 3:]))[0].numpy()
        assert np.allclose(H[t - 1] / H[t - 1, 2, 2], expected / expected[2, 2], rtol=1e-4, atol=1e-4)


def test_bev_video_and_summary(raw_run):
    out, summary = raw_run
    grid = BevGrid()  # conf default: x +-10 m, z 3-40 m, 5 cm a pixel
    bev = np.asarray(Image.open(out / "bev" / "000001.png"))
    assert bev.shape == (*grid.size, 3) == (740, 400, 3)
    # KITTI's lowest image row meets a level road about 6 m ahead (fy h / (H - 1 - cy)): nearer cells are black
    assert bev[int(grid.row_of(8.0))].any(axis=-1).mean() > 0.5 and not bev[int(grid.row_of(4.0))].any()
    capture = cv2.VideoCapture(str(out / "video.mp4"))
    frames = []
    while (frame := capture.read())[0]:
        frames.append(frame[1])
    bev_width = round(400 * NATIVE[0] / 740)
    assert len(frames) == N and frames[0].shape[:2] == (NATIVE[0] // 2 * 2, (2 * NATIVE[1] + bev_width) // 2 * 2)
    saved = json.loads((out / "summary.json").read_text())
    assert saved == summary and saved["frames"] == N
    assert saved["device"] == "cpu" and saved["precision"] == "32" and saved["model_fps"] > 0 and saved["end_to_end_fps"] > 0
    assert saved["scale"]["camera_height_m"] == 1.65 and "Ground-CNN" in saved["scale"]["source"]
    assert saved["intrinsics"]["source"].endswith("calib_cam_to_cam.txt (P_rect_02)")
    assert saved["working_size"] == [160, 64] and saved["native_size"] == [1242, 375]
    assert not [p for p in out.rglob(".*")]  # no temporary files left


def test_point_clouds_are_metric_coloured_plys_without_flying_pixels(raw_run):
    plyfile = pytest.importorskip("plyfile")
    out, _ = raw_run
    vertex = plyfile.PlyData.read(str(out / "cloud" / "000000.ply"))["vertex"]
    xyz = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1).astype(np.float64)
    assert 1000 < len(xyz) <= (NATIVE[0] // 2 + 1) * (NATIVE[1] // 2 + 1)  # conf default: every 2nd pixel
    assert ((xyz[:, 2] > 0) & (xyz[:, 2] <= 80.0)).all()
    K = raw_K()
    u = np.rint(K[0, 0] * xyz[:, 0] / xyz[:, 2] + K[0, 2]).astype(int)
    v = np.rint(K[1, 1] * xyz[:, 1] / xyz[:, 2] + K[1, 2]).astype(int)
    assert (u % 2 == 0).all() and (v % 2 == 0).all()
    metres = np.load(out / "depth" / "000000.npy")
    assert np.allclose(xyz[:, 2], metres[v, u], rtol=1e-5)  # each point sits at its pixel's depth
    image = read_image(RAW_FRAMES_20[0])
    assert np.array_equal(np.stack([vertex["red"], vertex["green"], vertex["blue"]], 1), image[v, u])


def test_python_api_gives_what_predict_py_writes(trained_checkpoint, raw_run):
    out, _ = raw_run
    predictor = Predictor.from_checkpoint(trained_checkpoint, device="cpu")
    frames = np.stack([read_image(p) for p in RAW_FRAMES_20[:3]])  # each frame depends on itself and its predecessor only
    result = predictor.predict(frames, raw_K())
    assert result.depth.shape == (3, *NATIVE) and result.rel_poses.shape == (2, 4, 4)
    assert np.allclose(result.depth[1], np.load(out / "depth" / "000001.npy"), rtol=1e-5)
    poses, _, _ = read_pose_file(out / "poses_kitti.txt")
    assert np.allclose(result.poses, poses[:3], atol=1e-7)
    assert np.allclose(result.homographies.reshape(2, -1), np.loadtxt(out / "homographies.txt")[:2], rtol=1e-5, atol=1e-8)
    assert result.bev.shape == (3, 740, 400, 3)
    assert np.array_equal(result.bev[1], np.asarray(Image.open(out / "bev" / "000001.png")))
    bf16 = Predictor(predictor.model, predictor.spec, device="cpu", precision="bf16")
    work = predictor.to_working(torch.from_numpy(frames[:1]).permute(0, 3, 1, 2).float() / 255)
    relative = (bf16.infer(work)["depth"] / predictor.infer(work)["depth"] - 1).abs()
    assert 0 < float(relative.max()) < 0.05  # the networks ran in bf16: close, but not bit-equal


def test_compiled_graphs_give_the_eager_outputs(trained_checkpoint):
    """compile=true (predict.py, evaluate.py): inductor with frozen weights, the same outputs to float rounding."""
    eager = Predictor.from_checkpoint(trained_checkpoint, device="cpu")
    compiled = Predictor(eager.model, eager.spec, device="cpu", compile=True)
    assert compiled.compiled and not eager.compiled
    frames = np.stack([read_image(p) for p in RAW_FRAMES_20[:2]])
    work = eager.to_working(torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255)
    K = torch.as_tensor(raw_K(), dtype=torch.float64)[None]
    a, b = eager.infer(work[1:], work[:1], K), compiled.infer(work[1:], work[:1], K)
    for key in ("raw_depth", "depth", "normal", "height", "s_T_t", "H"):
        assert torch.allclose(b[key], a[key], rtol=1e-4, atol=1e-6), key
    assert all(isinstance(run, torch._dynamo.eval_frame.OptimizedModule)
               for run in (compiled._run_depth, compiled._run_pose, compiled._run_ground))


def test_video_input_gives_timestamps_from_the_video_and_a_video_by_default(trained_checkpoint, tmp_path):
    video = tmp_path / "drive.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (NATIVE[1] // 2 * 2, NATIVE[0] // 2 * 2))
    for path in RAW_FRAMES_20:
        writer.write(cv2.imread(str(path))[: NATIVE[0] // 2 * 2, : NATIVE[1] // 2 * 2])
    writer.release()
    K = raw_K()
    out = tmp_path / "out"
    summary = run_predict(trained_checkpoint, video, out, f"intrinsics=[{K[0, 0]},{K[1, 1]},{K[0, 2]},{K[1, 2]}]", "stride=4")
    assert summary["frames"] == 5 and summary["input_kind"] == "video"
    used = [0, 4, 8, 12, 16]
    assert sorted(p.name for p in (out / "depth").glob("*.png")) == [f"{i:06d}.png" for i in used]  # input indices
    assert read_depth_png(out / "depth" / "000016.png").shape == (NATIVE[0] // 2 * 2, NATIVE[1])
    assert np.loadtxt(out / "poses_tum.txt")[:, 0] == pytest.approx(np.array(used) / 10.0)  # the video's 10 frames/s
    assert (out / "video.mp4").stat().st_size > 0


def test_kitti_odometry_folder_takes_its_calibration_and_times(trained_checkpoint, tmp_path):
    summary = run_predict(trained_checkpoint, ODOMETRY_07_20, tmp_path)
    assert summary["frames"] == N and summary["input_kind"] == "kitti_odometry"
    assert np.allclose(summary["intrinsics"]["K"], read_odometry_calib(ODOMETRY_07_20 / "calib.txt").K(0))  # grayscale: P0
    tum = np.loadtxt(tmp_path / "poses_tum.txt")
    assert tum.shape == (N, 8) and tum[1, 0] == pytest.approx(0.1038752, abs=1e-6)
    assert tum[:, 0] == pytest.approx(np.loadtxt(ODOMETRY_07_20 / "times.txt"), abs=1e-6)
    poses, _, _ = read_pose_file(tmp_path / "poses_kitti.txt")
    assert poses.shape == (N, 4, 4)
    assert np.loadtxt(tmp_path / "planes.txt").shape == (N, 4) and np.loadtxt(tmp_path / "homographies.txt").shape == (N - 1, 9)
    png = np.asarray(Image.open(tmp_path / "depth" / "000019.png"))
    assert png.dtype == np.uint16 and png.shape == (370, 1226)  # sequence 07's native size
    assert not (tmp_path / "video.mp4").exists()


def test_plain_folder_without_intrinsics_rescales_the_checkpoints_camera_with_a_warning(trained_checkpoint, tmp_path, caplog):
    folder = tmp_path / "frames"
    folder.mkdir()
    for path in RAW_FRAMES[:2]:
        shutil.copy(path, folder / path.name)
    with caplog.at_level(logging.WARNING, logger="roadsfm.prediction"):
        summary = run_predict(trained_checkpoint, folder, tmp_path / "out")
    assert "no intrinsics given" in caplog.text and "rescaled from 160x64 to 1242x375" in caplog.text
    K = np.asarray(summary["intrinsics"]["K"])
    assert K[0, 0] == pytest.approx(92.8 * 1242 / 160, rel=1e-4)  # the tiny world's fx at 160 px, rescaled


# ---------------------------------------------------------------------------- bad input
def test_unreadable_or_truncated_video_is_named(trained_checkpoint, tmp_path):
    video = tmp_path / "cut.mp4"
    video.write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(200))  # a header and nothing behind it
    with pytest.raises(DatasetError, match=r"video .*cut.mp4 cannot be opened"):
        run_predict(trained_checkpoint, video, tmp_path / "out")


def test_empty_folder_is_named(trained_checkpoint, tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match=r"input folder .*empty holds no images"):
        run_predict(trained_checkpoint, tmp_path / "empty", tmp_path / "out")


def test_a_kitti_raw_date_folder_is_pointed_at_its_drive_folders():
    date = FIXTURES_20 / "raw" / "2011_09_26"
    with pytest.raises(DatasetError, match=r"KITTI raw date folder: give one of its drive folders, e\.g\. "
                                           r"input=.*2011_09_26_drive_unknown_sync"):
        open_source(date)


def test_images_of_different_sizes_are_named(trained_checkpoint, tmp_path):
    folder = tmp_path / "mixed"
    folder.mkdir()
    shutil.copy(RAW_FRAMES[0], folder / "a.png")
    Image.fromarray(read_image(RAW_FRAMES[1])[:300, :1000]).save(folder / "b.png")
    with pytest.raises(DatasetError, match=r"image .*b.png is 1000x300, but the sequence's first frame \(.*a.png\) is 1242x375"):
        run_predict(trained_checkpoint, folder, tmp_path / "out")
    assert not (tmp_path / "out" / "poses_kitti.txt").exists()  # a failed run writes no partial tables


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("[721.5,721.5,609.6]", r"intrinsics must be a KITTI calib file or \[fx, fy, cx, cy\]"),
        ("[721.5,-1,609.6,172.9]", "need fx, fy > 0"),
        ("[721.5,721.5,2400,172.9]", "outside the 1242x375 input"),
        ("/nonexistent/calib.txt", "intrinsics file /nonexistent/calib.txt does not exist"),
    ],
)
def test_intrinsics_of_the_wrong_form_are_a_clear_error(trained_checkpoint, tmp_path, value, message):
    with pytest.raises(DatasetError, match=message):
        run_predict(trained_checkpoint, RAW_FRAMES[0], tmp_path / "out", f"intrinsics={value}")


def test_checkpoint_without_the_project_config_is_named(tmp_path):
    foreign = tmp_path / "foreign.ckpt"
    torch.save({"state_dict": {}}, foreign)
    with pytest.raises(ValueError, match=r"foreign.ckpt carries no roadsfm_config"):
        run_predict(foreign, RAW_FRAMES[0], tmp_path / "out")


def test_output_folder_that_cannot_be_written_is_named(trained_checkpoint, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(OSError, match=r"output_dir .*file/out cannot be written"):
        run_predict(trained_checkpoint, RAW_FRAMES[0], blocker / "out", run_dir=tmp_path / "run")


def test_an_interrupted_run_leaves_only_whole_files(trained_checkpoint, tmp_path, monkeypatch):
    interrupt_predict_at_frame(monkeypatch, 1)
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        run_predict(trained_checkpoint, RAW_DRIVE, out, "video=true")
    assert not [p for p in out.rglob(".*")]  # no temporary file survives
    assert not (out / "video.mp4").exists() and not (out / "summary.json").exists()
    assert [p.name for p in (out / "depth").iterdir()] == ["000000.png"]
    assert read_depth_png(out / "depth" / "000000.png").shape == NATIVE


def test_post_process_disparity_blends_the_mirrored_pass_by_columns():
    """Godard et al.'s rule: the left border from the flipped-back pass alone, the right border from the
    direct one alone, linear ramps, the mean in the middle; equal inputs come back unchanged."""
    from roadsfm.inference import post_process_disparity

    direct, flipped = torch.full((2, 1, 4, 100), 1.0), torch.full((2, 1, 4, 100), 3.0)
    out = post_process_disparity(direct, flipped, edge=0.05)
    assert torch.allclose(out[..., :5], flipped[..., :5]) and torch.allclose(out[..., -5:], direct[..., -5:])
    assert torch.allclose(out[..., 11:89], torch.full_like(out[..., 11:89], 2.0))
    left = out[0, 0, 0, 4:11]
    assert bool((left[1:] <= left[:-1]).all()) and 2.0 < float(left[3]) < 3.0  # the ramp from 3 down to the mean
    same = torch.rand(1, 1, 6, 40) + 0.1
    assert torch.allclose(post_process_disparity(same, same.clone()), same)
    with pytest.raises(ValueError, match="one shape"):
        post_process_disparity(direct, flipped[..., :50])
    with pytest.raises(ValueError, match="edge"):
        post_process_disparity(direct, flipped, edge=0.3)


def test_post_processed_predictor_blends_the_depth_of_the_mirrored_frame(trained_checkpoint):
    """post_process=true (evaluate.py): the depth is the blend of the plain predictor's depth on the frame and
    on its mirror image, flipped back; it is mirror-symmetric; the pose, plane and H are untouched."""
    from roadsfm.inference import post_process_disparity

    plain = Predictor.from_checkpoint(trained_checkpoint, device="cpu")
    processed = Predictor(plain.model, plain.spec, device="cpu", post_process=True)
    frames = np.stack([read_image(p) for p in RAW_FRAMES_20[:3]])
    work = plain.to_working(torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255)
    K = torch.as_tensor(raw_K(), dtype=torch.float64).expand(2, 3, 3)
    a, b = plain.infer(work[1:], work[:-1], K), processed.infer(work[1:], work[:-1], K)
    mirrored = plain.infer(work[1:].flip(-1))["raw_depth"].flip(-1)
    expected = 1.0 / post_process_disparity(1.0 / a["raw_depth"], 1.0 / mirrored)
    assert torch.allclose(b["raw_depth"], expected, rtol=1e-5)
    assert float((b["raw_depth"] / a["raw_depth"] - 1).abs().max()) > 1e-4  # the mirrored pass changed it
    assert torch.allclose(b["depth"], b["raw_depth"] * (processed.camera_height / b["height"]).view(-1, 1, 1, 1))
    for key in ("normal", "height", "s_T_t", "H"):
        assert torch.equal(a[key], b[key]), key
    flipped = processed.infer(work[1:].flip(-1))["raw_depth"]
    assert torch.allclose(flipped, b["raw_depth"].flip(-1), rtol=1e-4)


def test_predict_post_process_writes_the_blended_depth_and_says_so(trained_checkpoint, tmp_path):
    """predict.py post_process=true: the metric depth PNGs are the post-processed predictor's, and
    summary.json records the setting."""
    plain = run_predict(trained_checkpoint, RAW_DRIVE_20, tmp_path / "plain", "max_frames=2", "save_npy=true")
    processed = run_predict(trained_checkpoint, RAW_DRIVE_20, tmp_path / "pp", "max_frames=2", "save_npy=true", "post_process=true")
    assert plain["post_process"] is False and processed["post_process"] is True
    assert json.loads((tmp_path / "pp" / "summary.json").read_text())["post_process"] is True
    a, b = (np.load(tmp_path / name / "depth" / "000001.npy") for name in ("plain", "pp"))
    assert a.shape == b.shape == NATIVE and not np.allclose(a, b, rtol=1e-4)
    predictor = Predictor.from_checkpoint(trained_checkpoint, device="cpu", post_process=True)
    work = predictor.to_working(torch.from_numpy(read_image(RAW_FRAMES_20[1])[None]).permute(0, 3, 1, 2).float() / 255)
    assert predictor.post_process and predictor.infer(work)["depth"].shape[-2:] == predictor.size
