"""Frame-tuple datasets on real KITTI files and on a hand-made odometry-layout world: the sample dict,
intrinsics at working size, flips, augmentation draws, determinism, workers and bad input."""

import os
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from torch.utils.data import DataLoader

from roadsfm.data.augment import apply_color_jitter, draw_color_jitter
from roadsfm.data.dataset import (EpochSeededSampler, FLIP_PROBABILITY, KittiOdometryDataset, KittiRawDataset,
                                  sample_rng)
from roadsfm.data.io import DatasetError, MissingFileError, write_depth_png, write_mask
from roadsfm.data.kitti.calib import CalibError
from roadsfm.data.masks import MaskRule
from roadsfm.data.splits import SplitEntry
from roadsfm.geometry.warp import project, sample_image

FIX = Path(__file__).parent / "fixtures" / "kitti"
DRIVE = "2011_09_26/2011_09_26_drive_unknown_sync"
RAW_NATIVE = (375, 1242)
ODOM_SIZE = (64, 160)  # hand-made world: native size = working size
ODOM_K = np.array([[92.8, 0.0, 79.5], [0.0, 122.88, 31.5], [0.0, 0.0, 1.0]])

SAMPLE_KEYS = {"image", "image_aug", "K", "inv_K", "road_mask", "road_mask_valid", "depth_gt", "pose_gt",
               "plane_gt", "has_depth_gt", "has_pose_gt", "has_plane_gt", "index", "flipped", "stride"}


def link_tree(src: Path, dst: Path) -> None:
    """Mirror a fixture tree with symlinks (fast, and the originals stay untouched)."""
    for dirpath, _, files in os.walk(src):
        out = dst / Path(dirpath).relative_to(src)
        out.mkdir(parents=True, exist_ok=True)
        for f in files:
            os.symlink(Path(dirpath) / f, out / f)


def road_mask(h: int, w: int) -> np.ndarray:
    m = np.zeros((h, w), dtype=bool)
    m[int(0.6 * h):, :] = True
    m[int(0.6 * h):, : w // 5] = False  # asymmetric, so flips are visible
    return m


@pytest.fixture
def raw_root(tmp_path) -> Path:
    root = tmp_path / "raw"
    link_tree(FIX / "raw", root)
    for i in range(3):
        write_mask(root / DRIVE / "road_02" / "data" / f"{i:010d}.png", road_mask(*RAW_NATIVE))
    return root


def make_odometry_world(root: Path, frames: int = 12, sequences=(0,), planes: bool = True) -> Path:
    """A small KITTI-odometry-layout tree like the synthetic world writes: image_2, depth_2, road_2,
    planes_2.txt, calib.txt with P2 = [K | 0], poses moving 1 m forward a frame with a small yaw."""
    h, w = ODOM_SIZE
    rng = np.random.default_rng(0)
    P = np.hstack([ODOM_K, np.zeros((3, 1))]).reshape(-1)
    for seq in sequences:
        sd = root / "sequences" / f"{seq:02d}"
        (sd / "image_2").mkdir(parents=True)
        (sd / "calib.txt").write_text("".join(f"P{i}: " + " ".join(f"{v:.12e}" for v in P) + "\n" for i in range(4))
                                      + "Tr: " + " ".join(["1 0 0 0 0 1 0 0 0 0 1 0"]) + "\n")
        yy, xx = np.mgrid[0:h, 0:w]
        rows, plane_rows = [], []
        for f in range(frames):
            img = np.stack([(xx * 1.5 + f * 7) % 256, (yy * 3 + xx * 0.3) % 256,
                            rng.integers(60, 200, (h, w))], -1).astype(np.uint8)
            Image.fromarray(img).save(sd / "image_2" / f"{f:06d}.png")
            depth = np.where(yy > h // 2, 1.65 * ODOM_K[1, 1] / np.maximum(yy - ODOM_K[1, 2], 1), 0.0)
            write_depth_png(sd / "depth_2" / f"{f:06d}.png", np.minimum(depth, 200.0))
            write_mask(sd / "road_2" / f"{f:06d}.png", road_mask(h, w))
            yaw = 0.01 * f
            R = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
            rows.append(np.hstack([R, [[0.1 * f], [0.0], [1.0 * f]]]).reshape(-1))
            plane_rows.append([0.01, -0.9999, 0.0, 1.65 + 0.001 * f])
        (root / "poses").mkdir(exist_ok=True)
        np.savetxt(root / "poses" / f"{seq:02d}.txt", np.array(rows), fmt="%.9e")
        if planes:
            np.savetxt(sd / "planes_2.txt", np.array(plane_rows), fmt="%.9f")
    return root


@pytest.fixture
def odom_root(tmp_path) -> Path:
    return make_odometry_world(tmp_path / "world" / "odometry")


def odom_entries(n: int = 10, seq: str = "0"):
    return [SplitEntry(seq, f, "l") for f in range(1, n + 1)]


# ------------------------------------------------------------------ the sample dict
def test_raw_sample_dict_keys_shapes_dtypes(raw_root):
    ds = KittiRawDataset(raw_root, [SplitEntry(DRIVE, 1, "l")], 192, 640, train=False)
    s = ds[0]
    assert set(s) == SAMPLE_KEYS
    assert s["image"].shape == s["image_aug"].shape == (3, 3, 192, 640)
    assert s["image"].dtype == torch.float32 and 0 <= s["image"].min() and s["image"].max() <= 1
    assert torch.equal(s["image"], s["image_aug"])  # no augmentation outside training
    assert s["K"].shape == s["inv_K"].shape == (3, 3) and s["K"].dtype == torch.float32
    torch.testing.assert_close(s["K"] @ s["inv_K"], torch.eye(3), atol=1e-5, rtol=0)
    assert s["road_mask"].shape == (1, 192, 640) and set(s["road_mask"].unique().tolist()) == {0.0, 1.0}
    assert s["road_mask_valid"].dtype == torch.bool and bool(s["road_mask_valid"])
    assert s["depth_gt"].shape == (1, 192, 640) and bool(s["has_depth_gt"]) is False  # frame 1 has no scan
    assert s["pose_gt"].shape == (3, 4, 4) and not bool(s["has_pose_gt"])
    assert s["plane_gt"].shape == (4,) and not bool(s["has_plane_gt"])
    assert s["index"].dtype == torch.int64 and not bool(s["flipped"])


def test_raw_intrinsics_at_working_size_follow_the_pixel_centre_rule(raw_root):
    K = KittiRawDataset(raw_root, [SplitEntry(DRIVE, 1, "l")], 192, 640)[0]["K"].double()
    assert K[0, 0].item() == pytest.approx(721.5377 * 640 / 1242, rel=1e-6)  # 371.8006
    assert K[1, 1].item() == pytest.approx(721.5377 * 192 / 375, rel=1e-6)   # 369.4273
    assert K[0, 2].item() == pytest.approx((609.5593 + 0.5) * 640 / 1242 - 0.5, rel=1e-6)
    assert K[1, 2].item() == pytest.approx((172.854 + 0.5) * 192 / 375 - 0.5, rel=1e-6)
    assert K[0, 2].item() == pytest.approx(313.8621, abs=1e-3)


def test_crop_moves_the_principal_point_before_scaling(raw_root):
    K = KittiRawDataset(raw_root, [SplitEntry(DRIVE, 1, "l")], 192, 640, crop=(1, 55, 1241, 375))[0]["K"].double()
    assert K[0, 0].item() == pytest.approx(721.5377 * 640 / 1240, rel=1e-6)
    assert K[1, 2].item() == pytest.approx((172.854 - 55 + 0.5) * 192 / 320 - 0.5, rel=1e-6)


def test_raw_val_depth_is_velodyne_projected_at_working_size(raw_root):
    s = KittiRawDataset(raw_root, [SplitEntry(DRIVE, 0, "l")], 192, 640, frame_ids=[0, 1])[0]
    d = s["depth_gt"][0]
    assert bool(s["has_depth_gt"])
    # 16,293 points land at native size; at 0.27x the pixels, collisions leave fewer, nearest first
    assert 6000 < int((d > 0).sum()) < 16293
    assert 2.5 < d[d > 0].min().item() and d.max().item() < 80.0
    # the same scene as the native-size projection: median depth within 5 % of it
    from roadsfm.data.io import read_velodyne
    from roadsfm.data.kitti import project_velodyne, read_raw_calib

    calib = read_raw_calib(raw_root / "2011_09_26")
    native = project_velodyne(read_velodyne(raw_root / DRIVE / "velodyne_points/data/0000000000.bin"),
                              calib.velo_to_image(), RAW_NATIVE, offset=0)
    assert d[d > 0].median().item() == pytest.approx(float(np.median(native[native > 0])), rel=0.05)
    # the HDL-64E looks at most about 2 degrees up: far more points in the lower half than the top quarter
    assert int((d[:48] > 0).sum()) * 20 < int((d[96:] > 0).sum())


def test_training_samples_never_load_depth(raw_root):
    with pytest.raises(ValueError, match="not loaded for training"):
        KittiRawDataset(raw_root, [SplitEntry(DRIVE, 1, "l")], 192, 640, train=True, load_depth=True)
    s = KittiRawDataset(raw_root, [SplitEntry(DRIVE, 1, "l")], 192, 640, train=True)[0]
    assert not bool(s["has_depth_gt"]) and s["depth_gt"].abs().sum() == 0


def test_odometry_gt_pose_plane_depth(odom_root):
    ds = KittiOdometryDataset(odom_root, odom_entries(3), 64, 160, frame_ids=[0, -1, 1])
    s = ds[1]  # target frame 2
    assert bool(s["has_pose_gt"]) and bool(s["has_plane_gt"]) and bool(s["has_depth_gt"])
    torch.testing.assert_close(s["pose_gt"][0], torch.eye(4))
    # world moves +1 m in z a frame: the previous frame's camera sees target points 1 m further ahead
    assert s["pose_gt"][1][2, 3].item() == pytest.approx(1.0, abs=0.02)
    assert s["pose_gt"][2][2, 3].item() == pytest.approx(-1.0, abs=0.02)
    torch.testing.assert_close(s["pose_gt"][1] @ torch.linalg.inv(s["pose_gt"][1]), torch.eye(4), atol=1e-5, rtol=0)
    assert s["plane_gt"].tolist() == pytest.approx([0.01, -0.9999, 0.0, 1.652], abs=1e-6)
    ref = 1.65 * ODOM_K[1, 1] / (50 - ODOM_K[1, 2])
    assert s["depth_gt"][0, 50, 7].item() == pytest.approx(ref, abs=1 / 256)


def test_frame_strides_read_frames_two_apart_with_their_gt_pose(odom_root):
    # 12 frames: entries 1..10; stride 2 needs frames e-2 and e+2, so entries 2..9 have it
    ds = KittiOdometryDataset(odom_root, odom_entries(10), 64, 160, frame_ids=[0, -1, 1], frame_strides=[1, 2],
                              train=True, color_augment=False, flip_augment=False)
    assert ds.strides[0] == (1,) and ds.strides[-1] == (1,) and set(ds.strides[1:-1]) == {(1, 2)}
    plain = KittiOdometryDataset(odom_root, [SplitEntry("0", 4, "l")], 64, 160, frame_ids=[0, -1, 1, 2, -2],
                                 train=True, color_augment=False, flip_augment=False)
    seen = set()
    for epoch in range(8):
        s = ds[(3, epoch)]  # target frame 4
        stride = int(s["stride"])
        seen.add(stride)
        # the frames a stride reads, and the GT poses between them (1 m a frame forward)
        ref = plain[(0, epoch)]
        order = [0, 1, 2] if stride == 1 else [0, 4, 3]
        assert torch.equal(s["image"], ref["image"][order])
        torch.testing.assert_close(s["pose_gt"], ref["pose_gt"][order])
        assert s["pose_gt"][1][2, 3].item() == pytest.approx(float(stride), abs=0.02)
    assert seen == {1, 2}
    assert {int(ds[(0, e)]["stride"]) for e in range(8)} == {1}  # frame 1 has no frame -1


def test_frame_strides_leave_the_default_stream_and_evaluation_alone(odom_root):
    args = dict(frame_ids=[0, -1, 1], train=True)
    a = KittiOdometryDataset(odom_root, odom_entries(10), 64, 160, **args)
    b = KittiOdometryDataset(odom_root, odom_entries(10), 64, 160, frame_strides=[1], **args)
    for i in range(10):
        x, y = a[(i, 2)], b[(i, 2)]
        assert torch.equal(x["image_aug"], y["image_aug"]) and bool(x["flipped"]) == bool(y["flipped"])
    val = KittiOdometryDataset(odom_root, odom_entries(10), 64, 160, frame_ids=[0, -1, 1], frame_strides=[1, 2])
    assert {int(val[(i, e)]["stride"]) for i in range(10) for e in range(3)} == {1}
    for bad in ([2], [0, 1], []):
        with pytest.raises(ValueError, match="frame_strides"):
            KittiOdometryDataset(odom_root, odom_entries(3), 64, 160, frame_strides=bad, train=True)


def test_odometry_depth_is_downsampled_by_nearest_neighbour(odom_root):
    s = KittiOdometryDataset(odom_root, odom_entries(1), 32, 96, frame_ids=[0])[0]
    full = KittiOdometryDataset(odom_root, odom_entries(1), 64, 160, frame_ids=[0])[0]["depth_gt"][0]
    small = s["depth_gt"][0]
    # every value of the small map is one of the native map's values (no mixing across pixels)
    native_values = set(np.round(full.numpy().ravel(), 5))
    assert set(np.round(small.numpy().ravel(), 5)) <= native_values
    # row i of 32 samples native row floor((i + 0.5) * 2)
    assert small[20, 0].item() == full[41, 0].item()


def test_grayscale_odometry_frames_are_replicated_to_rgb(tmp_path):
    root = tmp_path / "odo"
    link_tree(FIX / "odometry", root)
    ds = KittiOdometryDataset(root, [SplitEntry("7", 1, "l")], 192, 608, camera="gray", use_masks=False)
    s = ds[0]
    assert s["image"].shape == (3, 3, 192, 608)
    assert torch.equal(s["image"][:, 0], s["image"][:, 1]) and torch.equal(s["image"][:, 1], s["image"][:, 2])
    assert bool(s["has_pose_gt"]) and s["pose_gt"][2][2, 3].item() < -0.05  # driving forward
    assert not bool(s["road_mask_valid"])
    assert s["K"][0, 0].item() == pytest.approx(707.0912 * 608 / 1226, rel=1e-6)


# ------------------------------------------------------------------ flips
def first_flipped_epoch(ds, index, want=True):
    for epoch in range(50):
        if (sample_rng(ds.seed, epoch, index).random() < FLIP_PROBABILITY) == want:
            return epoch
    raise AssertionError("no epoch with the wanted flip")


def test_flip_mirrors_images_mask_and_k(odom_root):
    ds = KittiOdometryDataset(odom_root, odom_entries(3), 64, 160, train=True, color_augment=False)
    plain = ds[(0, first_flipped_epoch(ds, 0, want=False))]
    flipped = ds[(0, first_flipped_epoch(ds, 0, want=True))]
    assert bool(flipped["flipped"]) and not bool(plain["flipped"])
    assert torch.equal(flipped["image"], plain["image"].flip(-1))
    assert torch.equal(flipped["road_mask"], plain["road_mask"].flip(-1))
    assert flipped["K"][0, 2].item() == pytest.approx(159 - plain["K"][0, 2].item(), abs=1e-5)
    # a mirrored world: x translations and the normal's x change sign, z stays
    assert flipped["pose_gt"][1][0, 3].item() == pytest.approx(-plain["pose_gt"][1][0, 3].item(), abs=1e-6)
    assert flipped["pose_gt"][1][2, 3].item() == pytest.approx(plain["pose_gt"][1][2, 3].item(), abs=1e-6)
    assert flipped["plane_gt"][0].item() == pytest.approx(-plain["plane_gt"][0].item())


def test_flipped_image_sampled_with_flipped_k_equals_the_sample(raw_root):
    """Points seen through K in the image look the same as the mirrored points seen through the flipped K
    in the flipped image: the flip keeps K and pixels consistent."""
    ds = KittiRawDataset(raw_root, [SplitEntry(DRIVE, 1, "l")], 192, 640, train=True, color_augment=False)
    plain = ds[(0, first_flipped_epoch(ds, 0, want=False))]
    flipped = ds[(0, first_flipped_epoch(ds, 0, want=True))]
    g = torch.Generator().manual_seed(0)
    pts = torch.stack([torch.rand(1, 20, 30, generator=g) * 16 - 8, torch.rand(1, 20, 30, generator=g) * 3 - 1,
                       torch.rand(1, 20, 30, generator=g) * 30 + 5], dim=1)  # (1, 3, 20, 30)
    mirrored = pts * torch.tensor([-1.0, 1.0, 1.0]).view(1, 3, 1, 1)
    pix, _ = project(pts, plain["K"][None])
    pix_f, _ = project(mirrored, flipped["K"][None])
    torch.testing.assert_close(pix_f[..., 0], 639 - pix[..., 0], atol=1e-3, rtol=0)
    a = sample_image(plain["image"][:1], pix)
    b = sample_image(flipped["image"][:1], pix_f)
    torch.testing.assert_close(a, b, atol=1e-4, rtol=0)


# ------------------------------------------------------------------ augmentation per sample
def test_one_colour_jitter_draw_applied_to_all_frames(odom_root):
    ds = KittiOdometryDataset(odom_root, odom_entries(10), 64, 160, train=True, flip_augment=False, seed=3)
    jittered = 0
    for i in range(10):
        s = ds[(i, 0)]
        params = draw_color_jitter(sample_rng(3, 0, i))  # the same stream the dataset used
        if params is None:
            assert torch.equal(s["image_aug"], s["image"])
            continue
        jittered += 1
        assert not torch.equal(s["image_aug"], s["image"])
        for f in range(3):  # frame by frame with the one draw reproduces the sample
            torch.testing.assert_close(s["image_aug"][f], apply_color_jitter(s["image"][f:f + 1], params)[0])
    assert 1 <= jittered <= 9


# ------------------------------------------------------------------ loading, workers, determinism
def collect(ds, workers, epoch=0, seed=0):
    sampler = EpochSeededSampler(len(ds), shuffle=True, seed=seed)
    sampler.set_epoch(epoch)
    loader = DataLoader(ds, batch_size=4, sampler=sampler, num_workers=workers)
    return list(loader)


def test_two_worker_loader_yields_every_sample_once_with_collated_shapes(odom_root):
    ds = KittiOdometryDataset(odom_root, odom_entries(10), 64, 160, train=True)
    batches = collect(ds, workers=2)
    assert [b["image"].shape[0] for b in batches] == [4, 4, 2]  # no drop_last needed
    assert sorted(torch.cat([b["index"] for b in batches]).tolist()) == list(range(10))
    assert batches[0]["image"].shape == (4, 3, 3, 64, 160) and batches[0]["K"].shape == (4, 3, 3)


def test_same_seed_same_batches_whatever_the_workers(odom_root):
    ds = KittiOdometryDataset(odom_root, odom_entries(10), 64, 160, train=True)
    a, b = collect(ds, workers=0), collect(ds, workers=2)
    for x, y in zip(a, b):
        assert torch.equal(x["index"], y["index"]) and torch.equal(x["flipped"], y["flipped"])
        assert torch.equal(x["image_aug"], y["image_aug"])


def test_epochs_and_seeds_change_order_and_augmentation(odom_root):
    sampler = EpochSeededSampler(10, shuffle=True, seed=0)
    sampler.set_epoch(0)
    e0 = [i for i, _ in sampler]
    sampler.set_epoch(1)
    assert e0 != [i for i, _ in sampler] and sorted(e0) == list(range(10))
    ds = KittiOdometryDataset(odom_root, odom_entries(10), 64, 160, train=True, color_augment=False)
    ds2 = KittiOdometryDataset(odom_root, odom_entries(10), 64, 160, train=True, color_augment=False, seed=1)
    flips = [bool(ds[(i, 0)]["flipped"]) for i in range(10)]
    assert flips != [bool(ds2[(i, 0)]["flipped"]) for i in range(10)]
    assert 1 <= sum(flips) <= 9


def test_sampler_advances_its_epoch_without_set_epoch():
    s = EpochSeededSampler(5, shuffle=True, seed=0)
    first, second = list(s), list(s)
    assert {e for _, e in first} == {0} and {e for _, e in second} == {1}


# ------------------------------------------------------------------ bad input
def test_working_size_not_divisible_by_32(raw_root):
    with pytest.raises(DatasetError, match="multiples of 32"):
        KittiRawDataset(raw_root, [SplitEntry(DRIVE, 1, "l")], 190, 640)


def test_split_frame_that_does_not_exist_names_the_file(raw_root):
    with pytest.raises(MissingFileError, match=r"target frame .*0000000010\.png does not exist"):
        KittiRawDataset(raw_root, [SplitEntry(DRIVE, 10, "l")], 192, 640)


@pytest.mark.parametrize("frame, role", [(0, "source frame -1"), (2, r"source frame \+1 .*0000000003\.png")])
def test_split_frame_whose_neighbour_does_not_exist(raw_root, frame, role):
    with pytest.raises(MissingFileError, match=role):
        KittiRawDataset(raw_root, [SplitEntry(DRIVE, frame, "l")], 192, 640)


def test_missing_image_of_the_right_camera(raw_root):
    with pytest.raises(MissingFileError, match="image_03"):
        KittiRawDataset(raw_root, [SplitEntry(DRIVE, 1, "r")], 192, 640)


def test_missing_calib_file_fails_in_the_constructor(raw_root):
    (raw_root / "2011_09_26" / "calib_velo_to_cam.txt").unlink()
    with pytest.raises(MissingFileError, match="calib_velo_to_cam.txt"):
        KittiRawDataset(raw_root, [SplitEntry(DRIVE, 1, "l")], 192, 640)


def test_calib_without_p2_fails_in_the_constructor(odom_root):
    calib = odom_root / "sequences" / "00" / "calib.txt"
    calib.write_text("".join(line + "\n" for line in calib.read_text().splitlines() if not line.startswith("P2")))
    with pytest.raises(CalibError, match=r"00/calib\.txt has no P2"):
        KittiOdometryDataset(odom_root, odom_entries(3), 64, 160)


def test_truncated_png_names_the_file_at_load_time(raw_root):
    target = raw_root / DRIVE / "image_02" / "data" / "0000000002.png"
    data = target.read_bytes()
    target.unlink()
    target.write_bytes(data[: len(data) // 2])
    ds = KittiRawDataset(raw_root, [SplitEntry(DRIVE, 1, "l")], 192, 640)  # existence is all that is checked up front
    with pytest.raises(DatasetError, match=r"0000000002\.png cannot be decoded"):
        ds[0]


def test_missing_masks_are_an_error_up_front(raw_root):
    (raw_root / DRIVE / "road_02" / "data" / "0000000001.png").unlink()
    with pytest.raises(MissingFileError, match=r"road_02/data/0000000001\.png"):
        KittiRawDataset(raw_root, [SplitEntry(DRIVE, 1, "l")], 192, 640)


def test_missing_masks_can_switch_the_homography_loss_off(raw_root):
    (raw_root / DRIVE / "road_02" / "data" / "0000000001.png").unlink()
    s = KittiRawDataset(raw_root, [SplitEntry(DRIVE, 1, "l")], 192, 640, missing_mask="skip_homography")[0]
    assert not bool(s["road_mask_valid"]) and s["road_mask"].sum() == 0


def test_mask_of_the_wrong_size_names_the_file(raw_root):
    write_mask(raw_root / DRIVE / "road_02" / "data" / "0000000001.png", np.ones((100, 300), bool))
    ds = KittiRawDataset(raw_root, [SplitEntry(DRIVE, 1, "l")], 192, 640)
    with pytest.raises(DatasetError, match=r"road mask .*0000000001\.png is 300x100, but its image .* is 1242x375"):
        ds[0]


def test_mask_rule_with_a_separate_tree_and_folder_name(raw_root, tmp_path):
    rule = MaskRule(folder="seg_{cam}", root=str(tmp_path / "masks"))
    img = raw_root / DRIVE / "image_02" / "data" / "0000000001.png"
    assert rule.mask_path(img, raw_root) == tmp_path / "masks" / DRIVE / "seg_02" / "data" / "0000000001.png"
    assert MaskRule().mask_path(raw_root / "sequences/09/image_2/000004.jpg", raw_root) == \
        raw_root / "sequences/09/road_2/000004.png"


def test_pose_file_shorter_than_the_split_needs(odom_root):
    poses = odom_root / "poses" / "00.txt"
    poses.write_text("".join(poses.read_text().splitlines(keepends=True)[:3]))
    with pytest.raises(DatasetError, match=r"00\.txt has 3 poses, but split line '0 2 l' needs frame 3"):
        KittiOdometryDataset(odom_root, odom_entries(3), 64, 160)


def test_raw_image_of_another_size_than_its_calibration(raw_root):
    target = raw_root / DRIVE / "image_02" / "data" / "0000000001.png"
    img = Image.open(target).resize((621, 188))
    target.unlink()
    img.save(target)
    ds = KittiRawDataset(raw_root, [SplitEntry(DRIVE, 1, "l")], 192, 640, use_masks=False)
    with pytest.raises(DatasetError, match=r"0000000001\.png is 621x188, but its calibration is for 1242x375"):
        ds[0]
