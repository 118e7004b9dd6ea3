"""KITTI readers on real files (tests/fixtures/kitti): calibration values, Eigen GT depth, poses, splits."""

from pathlib import Path

import numpy as np
import pytest

from roadsfm.data.io import DatasetError, MissingFileError, read_depth_png, read_mask, read_velodyne
from roadsfm.data.kitti.calib import (CalibError, read_calib_file, read_frame_calib, read_odometry_calib,
                                      read_raw_calib)
from roadsfm.data.kitti.depth import EIGEN_EXPORT_OFFSET, eigen_gt_depth, project_velodyne, scaled_projection
from roadsfm.data.kitti.odometry import KittiOdometryLayout, read_poses, read_times
from roadsfm.data.splits import parse_split_line, read_split_file, split_file

FIX = Path(__file__).parent / "fixtures" / "kitti"
RAW = FIX / "raw"
DRIVE = RAW / "2011_09_26" / "2011_09_26_drive_unknown_sync"
# Half a step of the depth PNG quantisation (metres x 256, rounded)
PNG_HALF_STEP = 0.5 / 256 + 1e-6


def test_raw_calib_p_rect_02_values():
    calib = read_raw_calib(RAW / "2011_09_26", camera=2)
    assert calib.K[0, 0] == pytest.approx(721.5377)
    assert calib.K[0, 2] == pytest.approx(609.5593)
    assert calib.K[1, 2] == pytest.approx(172.854)
    assert calib.image_size == (375, 1242)
    assert calib.P_rect[0, 3] == pytest.approx(44.85728)
    assert calib.R_rect_00[0, 1] == pytest.approx(9.837760e-03)
    assert calib.velo_to_cam[:3, 3] == pytest.approx([-4.069766e-03, -7.631618e-02, -2.717806e-01])


def test_raw_calib_skips_text_fields_and_keeps_all_numeric_keys():
    data = read_calib_file(RAW / "2011_09_26" / "calib_cam_to_cam.txt")
    assert "calib_time" not in data
    assert data["corner_dist"][0] == pytest.approx(0.0995)
    assert {f"P_rect_0{i}" for i in range(4)} <= set(data)


def test_odometry_calib_without_tr_parses_p0_to_p3():
    calib = read_odometry_calib(FIX / "odometry" / "sequences" / "07" / "calib.txt")
    assert calib.Tr is None
    assert calib.K(0)[0, 0] == pytest.approx(707.0912)
    assert calib.K(0)[0, 2] == pytest.approx(601.8873)
    assert calib.K(0)[1, 2] == pytest.approx(183.1104)
    assert calib.P[2][0, 3] == pytest.approx(46.88783)


def test_calib_without_p2_names_the_file_and_key(tmp_path):
    src = (FIX / "odometry" / "sequences" / "07" / "calib.txt").read_text().splitlines()
    bad = tmp_path / "calib.txt"
    bad.write_text("\n".join(line for line in src if not line.startswith("P2:")) + "\n")
    with pytest.raises(CalibError, match=r"calib\.txt has no P2"):
        read_odometry_calib(bad)


def test_missing_calib_file_is_a_missing_file_error(tmp_path):
    with pytest.raises(MissingFileError, match="calib_cam_to_cam.txt"):
        read_raw_calib(tmp_path)


def test_road_calib_plane_from_tr_cam_to_road():
    calib = read_frame_calib(FIX / "road" / "training" / "calib" / "um_000000.txt")
    assert calib.K(2)[0, 0] == pytest.approx(721.5377)
    normal, h = calib.road_plane()
    # camera about 1.6 m above the road, normal pointing up (-y), nearly level
    assert h == pytest.approx(1.5971344, abs=1e-6)
    assert np.linalg.norm(normal) == pytest.approx(1.0)
    assert normal[1] == pytest.approx(-0.99992, abs=1e-4)
    assert np.degrees(np.arccos(-normal[1])) < 1.0


def test_road_benchmark_gt_mask_reads_road_pixels():
    # magenta (255, 0, 255) = road, red = background: the road is where the blue channel is set
    from PIL import Image

    rgb = np.asarray(Image.open(FIX / "road" / "training" / "gt_image_2" / "um_road_000000.png").convert("RGB"))
    assert int((rgb[..., 2] > 0).sum()) == 61316
    assert read_mask(FIX / "road" / "training" / "gt_image_2" / "um_road_000000.png").shape == (375, 1242)


def test_velodyne_scan_has_expected_points():
    pts = read_velodyne(DRIVE / "velodyne_points" / "data" / "0000000000.bin")
    assert pts.shape == (114278, 4) and pts.dtype == np.float32


def test_truncated_velodyne_scan_is_an_error(tmp_path):
    bad = tmp_path / "0000000000.bin"
    bad.write_bytes((DRIVE / "velodyne_points" / "data" / "0000000000.bin").read_bytes()[:1000])
    with pytest.raises(DatasetError, match="not a multiple of 16"):
        read_velodyne(bad)


def test_velodyne_depth_matches_independent_derived_png_with_plain_rounding():
    """The kitti_samples curators' derived depth uses u = round(p/z) without the export's -1: with offset 0
    our projection reproduces it pixel for pixel (same valid set, values within PNG quantisation)."""
    calib = read_raw_calib(RAW / "2011_09_26")
    pts = read_velodyne(DRIVE / "velodyne_points" / "data" / "0000000000.bin")
    ref = read_depth_png(DRIVE / "proj_depth" / "velodyne_raw" / "image_02" / "0000000000.png")
    ours = project_velodyne(pts, calib.velo_to_image(), calib.image_size, offset=0)
    assert ours.shape == ref.shape == (375, 1242)
    assert np.array_equal(ours > 0, ref > 0)
    assert int((ref > 0).sum()) == 16293
    assert np.abs(ours - ref).max() <= PNG_HALF_STEP


def test_eigen_gt_depth_is_the_plain_projection_shifted_by_one_pixel():
    """The Eigen export's round(p/z) - 1 moves every point one pixel up and left of the derived PNG."""
    calib = read_raw_calib(RAW / "2011_09_26")
    pts = read_velodyne(DRIVE / "velodyne_points" / "data" / "0000000000.bin")
    ref = read_depth_png(DRIVE / "proj_depth" / "velodyne_raw" / "image_02" / "0000000000.png")
    gt = eigen_gt_depth(calib, pts)
    assert EIGEN_EXPORT_OFFSET == 1
    assert gt.shape == (375, 1242) and gt.dtype == np.float32
    assert np.array_equal(gt[:-1, :-1] > 0, ref[1:, 1:] > 0)
    assert np.abs(gt[:-1, :-1] - ref[1:, 1:]).max() <= PNG_HALF_STEP
    valid = gt[gt > 0]
    assert 2.5 < valid.min() and valid.max() < 80.0


def test_nearest_point_wins_on_a_shared_pixel():
    P = np.hstack([np.eye(3), np.zeros((3, 1))])  # velodyne = camera, K = I: pixel = (x/z, y/z)
    pts = np.array([[2.0, 2.0, 1.0, 0], [6.0, 6.0, 3.0, 0], [4.0, 4.0, 2.0, 0]], dtype=np.float32)
    depth = project_velodyne(pts, P, (4, 4), offset=0)
    assert depth[2, 2] == pytest.approx(1.0)
    assert (depth > 0).sum() == 1


def test_backward_points_are_dropped():
    P = np.hstack([np.eye(3), np.zeros((3, 1))])
    pts = np.array([[-1.0, 0.0, 1.0, 0]], dtype=np.float32)  # velodyne x < 0
    assert project_velodyne(pts, P, (4, 4), offset=0).sum() == 0


def test_scaled_projection_maps_pixel_centres_by_the_design_rule():
    calib = read_raw_calib(RAW / "2011_09_26")
    pts = read_velodyne(DRIVE / "velodyne_points" / "data" / "0000000000.bin")[::97, :3].astype(np.float64)
    pts = pts[pts[:, 0] > 5]
    def pix(P):
        q = pts @ P[:, :3].T + P[:, 3]
        return q[:, :2] / q[:, 2:]
    native, small = pix(calib.velo_to_image()), pix(scaled_projection(calib, (375, 1242), (192, 640)))
    np.testing.assert_allclose(small[:, 0], (native[:, 0] + 0.5) * 640 / 1242 - 0.5, atol=1e-9)
    np.testing.assert_allclose(small[:, 1], (native[:, 1] + 0.5) * 192 / 375 - 0.5, atol=1e-9)


def test_poses_and_times_of_sequence_07():
    poses = read_poses(FIX / "odometry" / "poses" / "07.txt")
    assert poses.shape == (5, 4, 4)
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-9)
    assert poses[1][2, 3] == pytest.approx(9.154274e-02)
    assert read_times(FIX / "odometry" / "sequences" / "07" / "times.txt")[1] == pytest.approx(0.1038752)


def test_odometry_layout_paths_follow_kitti(tmp_path):
    layout = KittiOdometryLayout(FIX / "odometry", camera="gray")
    assert layout.image_path("7", 2, "l") == FIX / "odometry" / "sequences" / "07" / "image_0" / "000002.png"
    assert layout.image_path("7", 2, "r").parent.name == "image_1"
    colour = KittiOdometryLayout(FIX / "odometry", camera="color")
    assert colour.image_path("9", 0, "l") == FIX / "odometry" / "sequences" / "09" / "image_2" / "000000.png"


def test_colour_camera_poses_are_camera_0_poses_moved_by_the_p2_offset():
    layout = KittiOdometryLayout(FIX / "odometry", camera="color")
    gray = KittiOdometryLayout(FIX / "odometry", camera="gray")
    p2, p0 = layout.poses("7", "l"), gray.poses("7", "l")
    # rotations are the same; a pure translation offset of the camera keeps them
    np.testing.assert_allclose(p2[:, :3, :3], p0[:, :3, :3], atol=1e-12)
    t_c = np.linalg.solve(layout.calib("7").P[2][:, :3], layout.calib("7").P[2][:, 3])
    # KITTI's colour camera 2 sits about 6 cm left of camera 0 (P2 = K [I | t_c])
    assert t_c[0] == pytest.approx(0.0610306, abs=1e-6)
    np.testing.assert_allclose(p2[1][:3, 3] - p0[1][:3, 3], t_c - p0[1][:3, :3] @ t_c, atol=1e-12)
    np.testing.assert_allclose(p2[0], np.eye(4), atol=1e-9)


def test_split_lines_raw_and_odom_formats(tmp_path):
    e = parse_split_line("2011_09_26/2011_09_26_drive_0002_sync 0000000069 l")
    assert (e.folder, e.frame, e.side) == ("2011_09_26/2011_09_26_drive_0002_sync", 69, "l")
    o = parse_split_line("9 0 r")
    assert (o.folder, o.frame, o.side) == ("9", 0, "r")
    f = tmp_path / "s" / "train_files.txt"
    f.parent.mkdir()
    f.write_text("7 1 l\n\n7 2 l\n")
    assert [x.frame for x in read_split_file(split_file(tmp_path, "s", "train_files.txt"))] == [1, 2]


@pytest.mark.parametrize("line, message", [
    ("image 12", "expected '<folder> <frame> <side>'"),
    ("7 x l", "not an integer"),
    ("7 3 c", "side must be 'l' or 'r'"),
])
def test_malformed_split_lines_name_file_and_line(tmp_path, line, message):
    f = tmp_path / "bad.txt"
    f.write_text(f"7 1 l\n{line}\n")
    with pytest.raises(DatasetError, match=message) as info:
        read_split_file(f)
    assert "bad.txt, line 2" in str(info.value)


def test_missing_split_file_says_where_to_get_the_lists(tmp_path):
    with pytest.raises(DatasetError, match="monodepth2"):
        split_file(tmp_path, "eigen_zhou", "train_files.txt")
