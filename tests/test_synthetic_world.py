"""The synthetic world's files and the consistency of its ground truth (on the session's `tiny` world, 160x64).

Every consistency check compares two independently written products of the generator (images,
depth PNGs, poses, planes, lidar scans, calib files) through the project's geometry code.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from roadsfm.data.synthetic import preset
from roadsfm.geometry.plane import plane_homography
from roadsfm.geometry.warp import backproject, project, sample_image


# --- readers written here from KITTI's documented formats (independent of the writer) --------------
def read_kitti_calib(path: Path) -> dict[str, np.ndarray]:
    """Monodepth2's / pykitti's reading: `key: v v v` lines, values that are not floats skipped."""
    out = {}
    for line in path.read_text().splitlines():
        key, value = line.split(":", 1)
        try:
            out[key] = np.array([float(x) for x in value.split()])
        except ValueError:
            pass
    return out


def read_png(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert img is not None, path
    return img


def read_poses(path: Path) -> np.ndarray:
    rows = np.loadtxt(path).reshape(-1, 3, 4)
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3] = rows
    return T


class Seq:
    """One odometry sequence of the world, loaded as float tensors."""

    def __init__(self, world: Path, seq: int) -> None:
        d = world / "odometry" / "sequences" / f"{seq:02d}"
        self.dir = d
        self.n = len(list((d / "image_2").glob("*.png")))
        self.K = read_kitti_calib(d / "calib.txt")["P2"].reshape(3, 4)[:, :3]
        self.poses = read_poses(world / "odometry" / "poses" / f"{seq:02d}.txt")
        self.planes = np.loadtxt(d / "planes_2.txt").reshape(-1, 4)

    def image(self, f: int) -> torch.Tensor:  # (1, 3, H, W) in [0, 1], RGB
        return torch.from_numpy(read_png(self.dir / "image_2" / f"{f:06d}.png")[..., ::-1].copy()).permute(2, 0, 1)[None].float() / 255

    def depth(self, f: int) -> torch.Tensor:  # (1, 1, H, W) metres, 0 = none
        return torch.from_numpy(read_png(self.dir / "depth_2" / f"{f:06d}.png").astype(np.float32) / 256.0)[None, None]

    def mask(self, kind: str, f: int) -> torch.Tensor:  # (1, 1, H, W) bool
        return torch.from_numpy(read_png(self.dir / f"{kind}_2" / f"{f:06d}.png") > 0)[None, None]

    def s_T_t(self, t: int, s: int) -> torch.Tensor:  # (1, 4, 4) T_{t->s} = inv(0_T_s) 0_T_t
        return torch.from_numpy(np.linalg.inv(self.poses[s]) @ self.poses[t]).float()[None]


@pytest.fixture(scope="module")
def world(tiny_world) -> Path:
    return tiny_world


@pytest.fixture(scope="module")
def meta(world) -> dict:
    return json.loads((world / "world.json").read_text())


@pytest.fixture(scope="module")
def sequences(world, meta) -> list[Seq]:
    return [Seq(world, s["id"]) for s in meta["sequences"]]


def moving_pairs(seq: Seq, min_step: float = 0.3):
    """Consecutive frames (t, t+1) between which the camera moved at least min_step metres."""
    for t in range(seq.n - 1):
        if np.linalg.norm(seq.poses[t + 1][:3, 3] - seq.poses[t][:3, 3]) >= min_step:
            yield t, t + 1


# --- layout and formats ---------------------------------------------------------------------------
def test_every_frame_has_image_depth_masks_lidar_in_both_layouts(world, meta):
    cfg = preset("tiny")
    for s in meta["sequences"]:
        n = s["frames"]
        odo = world / "odometry" / "sequences" / s["odometry"]
        drive = world / "raw" / s["raw_date"] / s["raw_drive"]
        for sub in ("image_2", "depth_2", "road_2", "dynamic_2", "vehicle_2"):
            assert sorted(p.name for p in (odo / sub).iterdir()) == [f"{f:06d}.png" for f in range(n)]
        for sub, ext in (("image_02", "png"), ("road_02", "png"), ("vehicle_02", "png"), ("velodyne_points", "bin")):
            assert sorted(p.name for p in (drive / sub / "data").iterdir()) == [f"{f:010d}.{ext}" for f in range(n)]
        assert len((odo / "times.txt").read_text().split()) == n
        assert len(np.loadtxt(odo / "planes_2.txt").reshape(-1, 4)) == n
        img = read_png(odo / "image_2" / "000000.png")
        assert img.shape == (cfg.height, cfg.width, 3) and img.dtype == np.uint8
        # raw images are the odometry images (hard links where the file system allows)
        assert (drive / "image_02" / "data" / "0000000000.png").read_bytes() == (odo / "image_2" / "000000.png").read_bytes()


def test_world_json_records_splits_size_K_and_camera_height(meta):
    cfg = preset("tiny")
    assert meta["splits"] == {"train": [0, 1], "val": [2], "test": [3]}
    assert meta["image_size"] == {"width": 160, "height": 64}
    np.testing.assert_allclose(meta["K"], cfg.intrinsics())
    assert meta["camera_height"] == 1.65
    assert [s["raw_drive"] for s in meta["sequences"]] == [f"2011_01_01_drive_{i:04d}_sync" for i in range(1, 5)]


def test_intrinsics_are_kitti_like_with_the_principal_point_at_the_centre():
    K = preset("default").intrinsics()
    assert K[0, 0] == pytest.approx(0.58 * 640) and K[1, 1] == pytest.approx(1.92 * 192)
    assert (K[0, 2], K[1, 2]) == ((640 - 1) / 2, (192 - 1) / 2)  # pixel centres at integers


def test_odometry_calib_has_P2_equal_to_K_zero_and_the_velodyne_Tr(sequences, meta):
    calib = read_kitti_calib(sequences[0].dir / "calib.txt")
    assert set(calib) == {"P0", "P1", "P2", "P3", "Tr"}
    P2 = calib["P2"].reshape(3, 4)
    np.testing.assert_allclose(P2[:, :3], meta["K"], rtol=1e-11)
    assert np.all(P2[:, 3] == 0)
    Tr = calib["Tr"].reshape(3, 4)
    np.testing.assert_allclose(Tr[:, :3] @ Tr[:, :3].T, np.eye(3), atol=1e-12)
    # velodyne x (forward) is camera z, velodyne z (up) is camera -y
    np.testing.assert_allclose(Tr[:, :3] @ [1, 0, 0], [0, 0, 1])
    np.testing.assert_allclose(Tr[:, :3] @ [0, 0, 1], [0, -1, 0])


def test_raw_calib_files_read_like_monodepth2_and_pykitti(world, meta):
    date = world / "raw" / "2011_01_01"
    cam = read_kitti_calib(date / "calib_cam_to_cam.txt")
    for i in range(4):
        for key in ("S", "K", "D", "R", "T", "S_rect", "R_rect", "P_rect"):
            assert f"{key}_{i:02d}" in cam, f"{key}_{i:02d}"
    assert "calib_time" not in cam and "corner_dist" in cam  # calib_time is text, as in KITTI
    np.testing.assert_allclose(cam["P_rect_02"].reshape(3, 4), np.hstack([meta["K"], np.zeros((3, 1))]), rtol=1e-6)
    # Monodepth2's generate_depth_map takes the image shape from S_rect_02 (W, H)
    assert cam["S_rect_02"][::-1].astype(int).tolist() == [64, 160]
    np.testing.assert_array_equal(cam["R_rect_00"].reshape(3, 3), np.eye(3))
    velo = read_kitti_calib(date / "calib_velo_to_cam.txt")
    assert set(velo) == {"R", "T", "delta_f", "delta_c"} and velo["R"].size == 9 and velo["T"].size == 3
    imu = read_kitti_calib(date / "calib_imu_to_velo.txt")
    assert imu["R"].size == 9 and imu["T"].size == 3


def test_poses_are_rigid_camera_to_world_of_frame_zero(sequences):
    for seq in sequences:
        np.testing.assert_allclose(seq.poses[0], np.eye(4), atol=1e-6)
        R = seq.poses[:, :3, :3]
        np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)
        assert np.allclose(np.linalg.det(R), 1.0, atol=1e-5)
        # the camera looks forward (+z) and drives forward: frame 0's z grows along the path
        assert seq.poses[-1][2, 3] > 0.5 * seq.n * 0.3


def test_ego_motion_is_kitti_like_and_the_suspension_moves_the_plane(sequences):
    for seq in sequences:
        steps = np.linalg.norm(np.diff(seq.poses[:, :3, 3], axis=0), axis=1)
        assert steps.max() <= 1.5 + 0.05  # m/frame, plus the suspension's few cm
        n, h = seq.planes[:, :3], seq.planes[:, 3]
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-8)
        tilt = np.degrees(np.arccos(-n[:, 1]))  # angle between N and the camera's up axis (0, -1, 0)
        assert tilt.max() < 3.5
        assert np.all(np.abs(h - 1.65) < 0.06)
        if seq.n >= 10:
            assert np.ptp(h) > 0.005 and tilt.max() > 0.2  # the plane really changes between frames


def test_depth_png_is_uint16_metres_times_256_with_zero_in_the_sky(sequences, world):
    cfg = preset("tiny")
    raw = read_png(sequences[0].dir / "depth_2" / "000000.png")
    assert raw.dtype == np.uint16 and raw.shape == (cfg.height, cfg.width)
    assert np.all(raw[0] == 0) or (raw[0] == 0).mean() > 0.3  # top row: mostly sky
    # bottom row centre is road: its z-depth from the GT plane, z = -h / (N^T K^-1 p), encoded as
    # round(256 z), i.e. within half a quantisation step (1/512 m) plus float32 rendering error.
    K = cfg.intrinsics()
    v, u = cfg.height - 1, cfg.width // 2
    n, h = sequences[0].planes[0, :3], sequences[0].planes[0, 3]
    expected = -h / (n @ np.linalg.inv(K) @ [u, v, 1.0])
    assert abs(raw[v, u] / 256.0 - expected) <= 1 / 512 + 1e-4


def test_split_files_follow_monodepth2_with_neighbours_in_train_and_val(world, meta):
    frames = {s["id"]: s["frames"] for s in meta["sequences"]}
    for split in ("train", "val", "test"):
        raw = (world / "splits" / "synthetic" / f"{split}_files.txt").read_text().split("\n")[:-1]
        odo = (world / "splits" / "synthetic_odom" / f"{split}_files.txt").read_text().split("\n")[:-1]
        assert len(raw) == len(odo) > 0
        for r, o in zip(raw, odo):
            folder, frame, side = r.split(" ")
            seq, frame2, side2 = o.split(" ")
            assert side == side2 == "l" and frame == frame2 and seq == str(int(seq))
            date, drive = folder.split("/")
            assert (world / "raw" / date / drive / "image_02" / "data" / f"{int(frame):010d}.png").is_file()
            n = frames[int(seq)]
            if split == "test":
                continue
            assert 1 <= int(frame) <= n - 2  # both neighbours exist
        seqs = sorted({int(o.split()[0]) for o in odo})
        assert seqs == meta["splits"][split]
    test = (world / "splits" / "synthetic_odom" / "test_files.txt").read_text().split("\n")[:-1]
    assert len(test) == sum(frames[s] for s in meta["splits"]["test"])  # every frame


# --- ground-truth consistency -------------------------------------------------------------------------
def test_reprojection_with_gt_depth_and_pose_reproduces_the_next_frame(sequences):
    """Warp I_{t+1} into t with D_t and T_{t->t+1}: static, visible, non-occluded pixels match.

    Threshold: median 0.01 (2.5 grey levels; measured 0.0034) leaves room for bilinear resampling
    of 160x64 anti-aliased texture; a pose wrong by a few cm or depth off by a few % breaks it on
    edges and markings. The unwarped frame must be at least 3x worse on the same pixels (measured 5x).
    """
    warped_err, still_err = [], []
    for seq in sequences:
        for t, s in moving_pairs(seq):
            I_t, I_s, D_t, D_s = seq.image(t), seq.image(s), seq.depth(t), seq.depth(s)
            K = torch.from_numpy(seq.K).float()[None]
            pix, z = project(backproject(D_t, torch.linalg.inv(K)), K, seq.s_T_t(t, s))
            warped, inside = sample_image(I_s, pix)
            # occlusion: the point must be what frame s sees there (its depth agrees within 3 %)
            d_s, _ = sample_image(D_s, pix, mode="nearest")
            dyn_s, _ = sample_image(seq.mask("dynamic", s).float(), pix, mode="nearest")
            valid = (D_t > 0) & (inside > 0) & (z > 0.5) & ((d_s - z).abs() < 0.03 * z) & ~seq.mask("dynamic", t) & (dyn_s == 0)
            err = (warped - I_t).abs().mean(1, keepdim=True)[valid]
            assert valid.float().mean() > 0.3, (seq.dir, t)
            warped_err.append(err)
            still_err.append((I_s - I_t).abs().mean(1, keepdim=True)[valid])
    warped_err, still_err = torch.cat(warped_err), torch.cat(still_err)
    assert warped_err.median() < 0.01
    assert warped_err.median() < still_err.median() / 3


def test_road_pixels_back_projected_with_gt_depth_lie_on_the_gt_plane(sequences):
    """N^T P + h = 0 within 1 cm (depth PNG quantisation is 2 mm) on every road pixel of every frame."""
    worst = 0.0
    for seq in sequences:
        K = torch.from_numpy(seq.K).float()[None]
        for f in range(seq.n):
            road = seq.mask("road", f)
            D = seq.depth(f)
            P = backproject(D, torch.linalg.inv(K))[0]  # (3, H, W)
            n, h = torch.from_numpy(seq.planes[f]).float()[:3], float(seq.planes[f][3])
            res = (torch.einsum("c,chw->hw", n, P) + h)[road[0, 0] & (D[0, 0] > 0)]
            assert res.numel() > 0.1 * road.numel()
            worst = max(worst, res.abs().max().item())
    assert worst < 0.01


def test_gt_road_homography_maps_road_pixels_of_t_onto_t_plus_1(sequences):
    """p_{t+1} ~ K (R - t N^T / h) K^-1 p_t on road pixels: the road looks the same there (median
    error below 0.01), and much better than the identity (the road's weak texture still moves)."""
    errs, ident = [], []
    for seq in sequences:
        K = torch.from_numpy(seq.K).float()[None]
        for t, s in moving_pairs(seq):
            N = torch.from_numpy(seq.planes[t][:3]).float()[None]
            h = torch.tensor([float(seq.planes[t][3])])
            H = plane_homography(K, seq.s_T_t(t, s), N, h)[0]
            _, _, hh, ww = seq.image(t).shape
            v, u = torch.meshgrid(torch.arange(hh).float(), torch.arange(ww).float(), indexing="ij")
            p = torch.stack([u, v, torch.ones_like(u)], -1) @ H.T
            pix = (p[..., :2] / p[..., 2:]).unsqueeze(0)
            warped, inside = sample_image(seq.image(s), pix)
            road_s, _ = sample_image(seq.mask("road", s).float(), pix, mode="nearest")
            valid = seq.mask("road", t) & (inside > 0) & (road_s > 0)
            errs.append((warped - seq.image(t)).abs().mean(1, keepdim=True)[valid])
            ident.append((seq.image(s) - seq.image(t)).abs().mean(1, keepdim=True)[valid])
    errs, ident = torch.cat(errs), torch.cat(ident)
    assert errs.numel() > 1000
    assert errs.median() < 0.01
    assert errs.mean() < 0.6 * ident.mean()


def test_lidar_projected_through_the_calib_files_reproduces_the_depth_maps(world, meta):
    """x = P_rect_02 R_rect_00 Tr_velo_to_cam X (Monodepth2's generate_depth_map): the projected
    lidar depth equals the depth map's, compared in inverse depth interpolated bilinearly (exact
    on planar surfaces) where the 2x2 neighbourhood holds one surface: median below 0.1 %, 95 % within
    0.5 % (measured: 0.006 % and 0.1 %; the last few % are curved tree crowns and the lidar's parallax,
    27 cm behind the camera). A calibration off by a few cm moves the median by far more."""
    date = world / "raw" / "2011_01_01"
    cam = read_kitti_calib(date / "calib_cam_to_cam.txt")
    velo = read_kitti_calib(date / "calib_velo_to_cam.txt")
    Tr = np.eye(4)
    Tr[:3, :3], Tr[:3, 3] = velo["R"].reshape(3, 3), velo["T"]
    R_rect = np.eye(4)
    R_rect[:3, :3] = cam["R_rect_00"].reshape(3, 3)
    P = cam["P_rect_02"].reshape(3, 4) @ R_rect @ Tr
    W, H = cam["S_rect_02"].astype(int)
    rel, count = [], 0
    for s in meta["sequences"]:
        seq = Seq(world, s["id"])
        for f in range(0, s["frames"], 3):
            pts = np.fromfile(date / s["raw_drive"] / "velodyne_points" / "data" / f"{f:010d}.bin", dtype=np.float32).reshape(-1, 4)
            assert pts.shape[0] > 1000 and np.all((pts[:, 3] >= 0) & (pts[:, 3] <= 1))
            x = np.hstack([pts[:, :3], np.ones((len(pts), 1))]) @ P.T
            front = x[:, 2] > 1.0
            u, v, z = x[front, 0] / x[front, 2], x[front, 1] / x[front, 2], x[front, 2]
            ok = (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
            u, v, z = u[ok], v[ok], z[ok]
            D = seq.depth(f)[0, 0].numpy().astype(np.float64)
            u0, v0 = np.floor(u).astype(int).clip(0, W - 2), np.floor(v).astype(int).clip(0, H - 2)
            quad = np.stack([D[v0, u0], D[v0, u0 + 1], D[v0 + 1, u0], D[v0 + 1, u0 + 1]])
            # one surface under the 2x2 neighbourhood (no depth edge): its four depths within 10 %
            good = np.all(quad > 0, axis=0) & (quad.max(0) < 1.1 * quad.min(0))
            inv = 1.0 / np.where(quad > 0, quad, 1.0)
            fu, fv = u - u0, v - v0
            inv_i = (inv[0] * (1 - fu) + inv[1] * fu) * (1 - fv) + (inv[2] * (1 - fu) + inv[3] * fu) * fv
            rel.append(np.abs(inv_i[good] * z[good] - 1.0))
            count += good.sum()
    rel = np.concatenate(rel)
    assert count > 5000
    assert np.median(rel) < 0.001
    assert np.quantile(rel, 0.95) < 0.005


def test_road_texture_is_weak_but_not_blank(sequences):
    """Asphalt away from markings: grey-level spread of a few levels (KITTI-like), never flat."""
    seq = sequences[0]
    img = seq.image(0)[0].mean(0)
    road = seq.mask("road", 0)[0, 0]
    vals = img[road] * 255
    core = vals[(vals > vals.median() - 20) & (vals < vals.median() + 20)]  # drop the paint
    assert 0.5 < core.std().item() < 8.0


def test_dynamic_mask_flags_the_pixels_that_do_not_follow_ego_motion(sequences):
    """Moved with the GT ego-motion, a static point lands where frame t+1 sees it (depth within 3 %);
    a point of a moving vehicle mostly does not (the vehicle moved about 1 m meanwhile; faces parallel
    to its motion keep their depth). Measured on the tiny world: 89 % of static pixels consistent (the
    rest disocclusions and depth edges at 160x64), 38 % of dynamic ones."""
    consistent = {True: [], False: []}
    for seq in sequences:
        K = torch.from_numpy(seq.K).float()[None]
        for t, s in moving_pairs(seq, min_step=0.0):
            D_t = seq.depth(t)
            pix, z = project(backproject(D_t, torch.linalg.inv(K)), K, seq.s_T_t(t, s))
            d_s, inside = sample_image(seq.depth(s), pix, mode="nearest")
            ok = (d_s - z).abs() < 0.03 * z
            valid = (D_t > 0) & (inside > 0) & (z > 0.5) & (d_s > 0)
            dyn = seq.mask("dynamic", t)
            for flag in (True, False):
                consistent[flag].append(ok[valid & (dyn == flag)].float())
    dyn, static = torch.cat(consistent[True]), torch.cat(consistent[False])
    assert dyn.numel() > 200  # the tiny world does show moving vehicles
    assert dyn.mean() < 0.5
    assert static.mean() > 0.85


def test_vehicle_mask_holds_every_car_the_moving_ones_and_the_parked(sequences):
    """vehicle_2 is a segmenter's vehicle class: every moving car's pixel (dynamic_2) and the parked cars', never
    the road's."""
    vehicle = dynamic = parked = 0
    for seq in sequences:
        for f in range(0, len(seq.poses), 5):
            veh, dyn, road = seq.mask("vehicle", f), seq.mask("dynamic", f), seq.mask("road", f)
            assert not (dyn & ~veh).any() and not (veh & road).any()
            vehicle, dynamic, parked = vehicle + int(veh.sum()), dynamic + int(dyn.sum()), parked + int((veh & ~dyn).sum())
    assert dynamic > 100 and parked > 100 and vehicle == dynamic + parked


def test_road_is_poor_in_keypoints_compared_with_the_rest_of_the_scene():
    """KITTI-like difficulty: ORB finds at most half as many keypoints per pixel on the road as
    elsewhere (measured on the default world: about a third)."""
    from roadsfm.data.synthetic.world import SequenceWorld

    cfg = preset("default")
    world = SequenceWorld(cfg, 0, 60)
    orb = cv2.ORB_create(3000, fastThreshold=10)
    on = off = road_px = other_px = 0
    for f in (10, 50):
        fr = world.render(f)
        kp = orb.detect(cv2.cvtColor(fr.image, cv2.COLOR_RGB2GRAY), None)
        hits = np.array([fr.road[int(round(k.pt[1])), int(round(k.pt[0]))] for k in kp])
        on, off = on + hits.sum(), off + (~hits).sum()
        road_px, other_px = road_px + fr.road.sum(), other_px + (~fr.road).sum()
    assert on > 0  # weak, not blank: markings, patches and cracks still give some
    assert on / road_px < 0.5 * off / other_px
