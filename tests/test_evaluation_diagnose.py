"""The plane diagnosis: mixed poses, pitch offsets, homography-loss landscapes and the road-ahead pitch."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix
from train_helpers import compose_config, tiny_overrides

import hydra
from roadsfm.evaluation.diagnose import (
    _format_plane,
    frame_yaw_deg,
    main,
    mixed_pose,
    tilt_landscape,
    tilt_normals,
    plane_diagnosis,
    road_ahead_pitch_deg,
    motion_yaw_deg,
    rotation_errors_deg,
    SKY_DEPTH_M,
    yaw_diagnosis,
    yaw_statistics,
    yawed_pose,
)
from roadsfm.evaluation.ground import normal_tilts_deg
from roadsfm.evaluation.odometry import relative_yaw_deg
from roadsfm.geometry.pose import relative_transform
from roadsfm.models import DepthNet, PoseNet
from roadsfm.module import LossSettings, RoadSfMModule

KITTI_GT = Path(__file__).parent / "fixtures" / "kitti_odometry" / "gt"


def pose(axis_angle_deg, t) -> torch.Tensor:
    T = torch.eye(4).repeat(1, 1, 1)
    T[0, :3, :3] = axis_angle_to_rotation_matrix(torch.deg2rad(torch.tensor([axis_angle_deg], dtype=torch.float32)))[0]
    T[0, :3, 3] = torch.tensor(t, dtype=torch.float32)
    return T


def test_rotation_error_is_the_axis_angle_of_pred_against_truth():
    gt = pose([0.3, 0.0, 0.0], [0.0, 0.0, 1.0])
    pred = pose([0.0, 0.5, 0.0], [0.0, 0.0, 1.0]) @ gt  # an extra 0.5 deg of yaw on top of the truth
    assert rotation_errors_deg(pred, gt)[0].tolist() == pytest.approx([0.0, 0.5, 0.0], abs=1e-4)


def test_mixed_pose_takes_one_part_of_the_error_and_the_rest_from_the_truth():
    gt = pose([0.1, -0.2, 0.05], [0.02, -0.01, 1.0])
    pred = pose([0.4, 0.3, -0.2], [0.1, 0.05, 1.3])
    errors = rotation_errors_deg(pred, gt)[0]
    assert torch.equal(mixed_pose(pred, gt, "true"), gt)
    assert torch.equal(mixed_pose(pred, gt, "predicted"), pred)
    for axis, name in enumerate(("rotation_x", "rotation_y", "rotation_z")):
        mixed = mixed_pose(pred, gt, name)
        expected = torch.zeros(3)
        expected[axis] = errors[axis]
        assert rotation_errors_deg(mixed, gt)[0].tolist() == pytest.approx(expected.tolist(), abs=1e-4)
        assert torch.equal(mixed[:, :3, 3], gt[:, :3, 3])
    rotation = mixed_pose(pred, gt, "rotation")
    assert torch.allclose(rotation[:, :3, :3], pred[:, :3, :3]) and torch.equal(rotation[:, :3, 3], gt[:, :3, 3])
    translation = mixed_pose(pred, gt, "translation")
    assert torch.equal(translation[:, :3, :3], gt[:, :3, :3]) and torch.equal(translation[:, :3, 3], pred[:, :3, 3])
    direction, length = mixed_pose(pred, gt, "direction")[0, :3, 3], mixed_pose(pred, gt, "length")[0, :3, 3]
    t_gt, t_pred = gt[0, :3, 3], pred[0, :3, 3]
    assert direction.norm().item() == pytest.approx(t_gt.norm().item(), rel=1e-6)
    assert torch.allclose(direction / direction.norm(), t_pred / t_pred.norm(), atol=1e-6)
    assert length.norm().item() == pytest.approx(t_pred.norm().item(), rel=1e-6)
    assert torch.allclose(length / length.norm(), t_gt / t_gt.norm(), atol=1e-6)
    with pytest.raises(ValueError, match="pose source must be one of"):
        mixed_pose(pred, gt, "yaw")


@pytest.fixture(scope="module")
def val_batches(tiny_world, tmp_path_factory):
    cfg = compose_config("train", tiny_overrides(tiny_world) + ["data.batch_size=4"], tmp_path_factory.mktemp("diag"))
    datamodule = hydra.utils.instantiate(cfg.data)
    datamodule.setup("fit")
    return list(itertools.islice(iter(datamodule.val_dataloader()), 1))


def test_landscape_under_the_true_pose_is_lowest_at_the_true_plane(val_batches):
    b = val_batches[0]
    offsets = [-2.0, -1.0, 0.0, 1.0, 2.0]
    loss = tilt_landscape(b["image"][:, 0], b["image"][:, 2], b["K"], b["pose_gt"][:, 2], b["plane_gt"], b["road_mask"], offsets)
    assert loss.shape == (5,)
    # at 160x64 the loss rises by about 13 % over 2 deg either way (0.0078 -> 0.0088 / 0.0090)
    assert loss[0] > loss[1] > loss[2] < loss[3] < loss[4]
    assert loss[0] > 1.1 * loss[2] and loss[4] > 1.1 * loss[2]


def test_roll_moves_the_road_homography_less_than_pitch(val_batches):
    # forward motion over the road: a sideways tilt changes depth across the image, a forward tilt along it
    b = val_batches[0]
    args = (b["image"][:, 0], b["image"][:, 2], b["K"], b["pose_gt"][:, 2], b["plane_gt"], b["road_mask"], [0.0, 2.0])
    pitch, roll = tilt_landscape(*args, tilt="pitch"), tilt_landscape(*args, tilt="roll")
    assert roll[1] - roll[0] < 0.5 * (pitch[1] - pitch[0])


class TruePoseModel:
    """Stands in for a RoadSfMModule whose Pose-CNN is exact: it answers each batch with that batch's GT poses."""

    def __init__(self, batches, scale: float = 1.0, pitch_offset_deg: float | None = None):
        self.truth = iter([(b["pose_gt"][:, 1:].clone(), b["plane_gt"][:, :3]) for b in batches])
        self.scale, self.pitch_offset_deg = scale, pitch_offset_deg

        self.heights = iter([b["plane_gt"][:, 3].clone() for b in batches])
        self.camera_height = 1.65  # h_c of the scale step (its heights are the true ones, metric)

    def __call__(self, images):
        T, normal = next(self.truth)
        height = next(self.heights)
        T[..., :3, 3] *= self.scale
        out = {"s_T_t": T}
        if self.pitch_offset_deg is not None:  # a Ground-CNN that is off by a constant pitch (its height exact)
            out["normal"], out["height"] = tilt_normals(normal, self.pitch_offset_deg), height
        return out


def test_diagnosis_of_an_exact_pose_has_no_error_and_one_landscape(val_batches):
    offsets = [-1.0, 0.0, 1.0]
    result = plane_diagnosis(TruePoseModel(val_batches), val_batches, [0, -1, 1], offsets)
    assert result["samples"] == 4 and set(result["frames"]) == {"-1", "1"}
    assert result["ground"] is None  # no Ground-CNN output
    frame = result["frames"]["1"]
    assert frame["rotation_error_deg"]["rms"] == pytest.approx([0, 0, 0], abs=1e-3)
    assert frame["rotation_gain"]["slope"] == pytest.approx([1.0, 1.0, 1.0], abs=1e-3)
    assert frame["rotation_gain"]["corr"] == pytest.approx([1.0, 1.0, 1.0], abs=1e-3)
    assert frame["translation_error_m"]["rms"] == pytest.approx([0, 0, 0], abs=1e-6)
    assert frame["shift_px"]["predicted"] == pytest.approx(0.0, abs=1e-3)
    assert frame["shift_px"]["tilt_1deg"] > 0.05
    losses = {source: s["loss"] for source, s in frame["landscape"].items()}
    for source, loss in losses.items():
        assert loss == pytest.approx(losses["true"], rel=1e-4), source
        assert frame["landscape"][source]["best_offset_deg"] == 0.0


def test_diagnosis_sees_a_too_long_translation_in_its_length_only(val_batches):
    result = plane_diagnosis(TruePoseModel(val_batches, scale=1.2), val_batches, [0, -1, 1], [0.0])
    frame = result["frames"]["1"]
    assert frame["rotation_error_deg"]["rms"] == pytest.approx([0, 0, 0], abs=1e-3)
    assert frame["shift_px"]["translation"] > 0.1 and frame["shift_px"]["rotation"] == pytest.approx(0.0, abs=1e-3)
    landscape = frame["landscape"]
    assert landscape["direction"]["loss"] == pytest.approx(landscape["true"]["loss"], rel=1e-4)
    assert landscape["length"]["loss"] == pytest.approx(landscape["predicted"]["loss"], rel=1e-4)
    assert landscape["length"]["loss"][0] > landscape["true"]["loss"][0]


def test_road_step_source_reads_the_step_length_off_the_road(val_batches):
    # steps 20 % too long under the exact plane: the road gives the length back whatever the Pose-CNN's length, so
    # the road-step pose's landscape is lowest at the true plane where the Pose-CNN's is lowest 1 deg off. The sweep
    # reads the model's E_t grids, scored at the batch's resolution (road_step_downsample 1, evaluate.py's default,
    # not the model's step_sweep_downsample): at 160x64 it needs that to get within 2-6 cm.
    offsets, sources = [-1.0, -0.5, 0.0, 0.5, 1.0], ("true", "predicted", "road_step")
    # scale mode none: the stand-in's heights are metric already, so the road step reads its plane as it is (s = 1)
    grids = LossSettings.from_mapping({"step_sweep_resolution_m": 0.05, "step_sweep_downsample": 2, "scale_mode": "none"})
    results = {}
    for scale in (1.0, 1.2):
        model = TruePoseModel(val_batches, scale=scale, pitch_offset_deg=0.0)
        model.loss_settings = grids
        results[scale] = plane_diagnosis(model, val_batches, [0, -1, 1], offsets, sources=sources)
    for fid in ("-1", "1"):
        frame, exact = results[1.2]["frames"][fid], results[1.0]["frames"][fid]
        road, pose_cnn = frame["road_step"]["translation_error_m"]["rms"], frame["translation_error_m"]["rms"]
        assert frame["road_step"]["used"] == 1.0
        assert road[2] < 0.5 * pose_cnn[2] and pose_cnn[2] > 0.15  # forward: 20 % of the step, then 2-6 cm
        assert frame["road_step"] == exact["road_step"]  # the length is the road's, not the Pose-CNN's
        landscape = frame["landscape"]
        assert landscape["road_step"]["best_offset_deg"] == 0.0 and landscape["predicted"]["best_offset_deg"] == 1.0
        assert landscape["road_step"]["loss"][2] < landscape["predicted"]["loss"][2]
    assert "road-step translation error" in _format_plane(results[1.2])
    # the resolution is the argument's: at 2 (160x64 scored at 80x32) the lengths move
    model = TruePoseModel(val_batches, scale=1.2, pitch_offset_deg=0.0)
    model.loss_settings = grids
    coarse = plane_diagnosis(model, val_batches, [0, -1, 1], offsets, sources=sources, road_step_downsample=2)
    assert coarse["frames"]["1"]["road_step"] != results[1.2]["frames"]["1"]["road_step"]
    # the default sources leave it out; asked for without a Ground-CNN, it is refused
    assert "road_step" not in plane_diagnosis(TruePoseModel(val_batches, pitch_offset_deg=0.0), val_batches, [0, -1, 1], [0.0])["frames"]["1"]
    with pytest.raises(ValueError, match="road_step source needs a model with a Ground-CNN"):
        plane_diagnosis(TruePoseModel(val_batches), val_batches, [0, -1, 1], [0.0], sources=("road_step",))
    with pytest.raises(ValueError, match="pose source must be one of"):
        plane_diagnosis(TruePoseModel(val_batches), val_batches, [0, -1, 1], [0.0], sources=("road",))


def test_diagnosis_needs_ground_truth_poses_and_planes(val_batches):
    batch = dict(val_batches[0])
    batch["has_plane_gt"] = torch.zeros_like(batch["has_plane_gt"])
    with pytest.raises(ValueError, match="needs GT poses and planes"):
        plane_diagnosis(TruePoseModel([batch]), [batch], [0, -1, 1], [0.0])


def kitti_like_drive(pitch_deg: np.ndarray, grade: float = 0.0, step: float = 1.0) -> np.ndarray:
    """Camera-to-world poses (N, 4, 4) in KITTI's world (camera 0: x right, y down, z forward) driving
    straight on with the camera pitched by pitch_deg about x and the road climbing by `grade` (dy/dz < 0)."""
    n = len(pitch_deg)
    T = np.tile(np.eye(4), (n, 1, 1))
    for i, p in enumerate(np.radians(pitch_deg)):
        c, s = math.cos(p), math.sin(p)
        T[i, :3, :3] = [[1, 0, 0], [0, c, -s], [0, s, c]]
        T[i, :3, 3] = [0.0, -grade * step * i, step * i]
    return T


def test_road_ahead_pitch_follows_the_camera_pitch_over_a_flat_road():
    pitch = 0.8 * np.sin(np.arange(60) / 4.0)
    T = kitti_like_drive(pitch)
    # the road's upward normal (0, -1, 0) of KITTI's world, in each camera frame
    normals = np.einsum("nji,j->ni", T[:, :3, :3], np.array([0.0, -1.0, 0.0]))
    measured = road_ahead_pitch_deg(T, (5.0, 25.0))
    expected = normal_tilts_deg(normals)[0]
    finite = np.isfinite(measured)
    assert finite[:30].all() and not finite[-5:].any()  # the last frames have no 25 m ahead
    np.testing.assert_allclose(measured[finite], expected[finite], atol=1e-9)


def test_road_ahead_pitch_of_a_climb_is_its_grade():
    measured = road_ahead_pitch_deg(kitti_like_drive(np.zeros(40), grade=0.05), (5.0, 25.0))
    # N = (0, -1, -0.05) normalised, so atan2(N_z, -N_y) = -atan(0.05)
    assert np.nanmean(measured) == pytest.approx(-math.degrees(math.atan(0.05)), abs=1e-6)


def test_trajectory_command_measures_kitti_ground_truth(tmp_path, capsys):
    out = tmp_path / "pitch.json"
    assert main(["trajectory", str(KITTI_GT / "04.txt"), "--out", str(out)]) == 0
    result = json.loads(out.read_text())[str(KITTI_GT / "04.txt")]
    # sequence 04: 271 frames, a straight 394 m road; the last 6 have no 25 m ahead
    assert result["frames"] == 265
    assert result["std_deg"] == pytest.approx(0.228, abs=0.002)
    assert "road-ahead pitch" in capsys.readouterr().out


def circle_drive(radius: float, steps: np.ndarray) -> np.ndarray:
    """Camera-to-world poses (N, 4, 4), KITTI's world (y down), turning right on a circle of `radius` metres
    by steps (N,) metres a frame (entry 0 ignored), the camera looking along the path."""
    arc = np.cumsum(np.concatenate([[0.0], steps[1:]]))
    T = np.tile(np.eye(4), (len(arc), 1, 1))
    for i, a in enumerate(arc / radius):  # heading, turned right about the camera's y axis
        c, s = math.cos(a), math.sin(a)
        T[i, :3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        T[i, :3, 3] = [radius * (1 - c), 0.0, radius * s]
    return T


def test_frame_yaw_is_the_turn_between_moving_frames():
    steps = np.array([0.0, 1.0, 1.0, 0.0, 0.0, 0.5, 1.5])  # two frames at a standstill
    yaw = frame_yaw_deg(circle_drive(40.0, steps))
    np.testing.assert_allclose(yaw, np.degrees(np.array([1.0, 1.0, 0.5, 1.5]) / 40.0), atol=1e-9)  # right: positive
    assert yaw_statistics(yaw) == {"pairs": 4, "std_deg": round(float(yaw.std()), 3), "share_above_0.1_deg": 1.0,
                                   "share_above_0.5_deg": 1.0, "share_above_1_deg": 0.75}  # 1.43, 1.43, 0.72, 2.15 deg
    np.testing.assert_allclose(frame_yaw_deg(kitti_like_drive(np.zeros(10))), 0.0, atol=1e-12)


def test_trajectory_command_measures_how_much_kitti_turns(tmp_path):
    out = tmp_path / "yaw.json"
    files = [str(KITTI_GT / f"{seq}.txt") for seq in ("04", "09", "10")]
    assert main(["trajectory", *files, "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result[files[0]]["yaw"]["std_deg"] < 0.05  # 04: a straight road
    assert result[files[1]]["yaw"]["share_above_0.5_deg"] == pytest.approx(0.448, abs=0.002)  # 09: a winding drive
    pooled = np.concatenate([frame_yaw_deg(np.loadtxt(f).reshape(-1, 3, 4)) for f in files])
    assert result["all"]["yaw"] == yaw_statistics(pooled)
    assert result["all"]["yaw"]["pairs"] == sum(result[f]["yaw"]["pairs"] for f in files)


def test_trajectory_command_names_a_bad_poses_file(tmp_path, capsys):
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3\n")
    with pytest.raises(SystemExit):
        main(["trajectory", str(bad)])
    assert "bad.txt" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["trajectory", str(tmp_path / "missing.txt")])
    assert "missing.txt does not exist" in capsys.readouterr().err


def test_diagnosis_reports_the_ground_cnns_offset_on_the_same_batches(val_batches):
    result = plane_diagnosis(TruePoseModel(val_batches, pitch_offset_deg=0.7), val_batches, [0, -1, 1], [0.0])
    assert result["ground"]["pitch"]["bias_deg"] == pytest.approx(0.7, abs=1e-4)
    assert result["ground"]["pitch"]["error_std_deg"] == pytest.approx(0.0, abs=1e-4)
    assert result["ground"]["frames"] == 4


def test_valley_under_the_true_pose_is_lowest_at_the_true_scale_and_plane_and_the_depth_term_steepens_it(val_batches):
    from roadsfm.evaluation.diagnose import valley_landscape

    result = valley_landscape(val_batches, (0, -1, 1), scales=(0.8, 1.0, 1.2), offsets_deg=(-1.0, 0.0, 1.0, 2.0),
                              weights=(0.0, 0.1))
    for rows in result["weights"].values():
        at_one = rows[1]
        assert at_one["scale"] == 1.0 and at_one["best_offset_deg"] == 0.0 and at_one["rise"] == 0.0
    flat, tied = result["weights"]["0.0"], result["weights"]["0.1"]
    # along the valley E_h alone rises little; with E_r the same scale error costs several times more
    for i in (0, 2):
        assert tied[i]["rise"] > 3 * flat[i]["rise"] > 0


def test_valley_command_prints_and_writes_the_scan(tiny_world, tmp_path, capsys):
    out = tmp_path / "valley.json"
    overrides = [o for o in tiny_overrides(tiny_world)[:6] if not o.startswith("data.batch_size")]
    assert main(["valley", *overrides, "--batches", "1", "--batch-size", "2", "--scales", "1.0", "1.1",
                 "--offsets", "0", "1", "--weights", "0", "0.1", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "w = 0.1: k 1.00:" in printed
    written = json.loads(out.read_text())
    assert written["samples"] == 2 and set(written["weights"]) == {"0.0", "0.1"}


def _budget_case(n: int = 3):
    """n pairs of a camera 1.65 m above a level road, driving 1 m forward and turning 0.5 deg a frame."""
    gt_T = torch.cat([pose([0.0, 0.5, 0.0], [0.0, 0.0, -1.0]).double() for _ in range(n)])
    planes = torch.tensor([[0.0, -1.0, 0.0, 1.65]] * n, dtype=torch.float64)
    K = torch.tensor([[360.0, 0.0, 160.0], [0.0, 360.0, 48.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    mask = np.zeros((96, 320), dtype=bool)
    mask[60:, :] = True
    return gt_T, planes, K, [mask] * n


def test_error_budget_of_an_exact_prediction_is_zero_everywhere():
    from roadsfm.evaluation.diagnose import homography_error_budget

    gt_T, planes, K, masks = _budget_case()
    budget = homography_error_budget(gt_T, gt_T, planes, planes, K, masks)
    assert budget["pairs"] == 3
    assert all(v["mean_px"] < 1e-6 for k, v in budget.items() if isinstance(v, dict) and "mean_px" in v)


def test_error_budget_puts_a_too_long_translation_in_its_length_alone():
    from roadsfm.evaluation.diagnose import homography_error_budget

    gt_T, planes, K, masks = _budget_case()
    pred_T = gt_T.clone()
    pred_T[:, :3, 3] *= 1.2
    budget = homography_error_budget(pred_T, gt_T, planes, planes, K, masks)
    assert budget["ours"]["mean_px"] > 1.0
    assert budget["true pose but our length"]["mean_px"] == pytest.approx(budget["ours"]["mean_px"], rel=1e-9)
    assert budget["true pose but our translation"]["mean_px"] == pytest.approx(budget["ours"]["mean_px"], rel=1e-9)
    for part in ("true pose but our rotation", "true pose but our direction", "true pose, our plane"):
        assert budget[part]["mean_px"] < 1e-6, part
    assert budget["translation_length_m"]["pred_mean"] == pytest.approx(1.2)


def test_error_budget_checks_its_shapes():
    from roadsfm.evaluation.diagnose import homography_error_budget

    gt_T, planes, K, masks = _budget_case()
    with pytest.raises(ValueError, match="pred_planes"):
        homography_error_budget(gt_T, gt_T, planes[:2], planes, K, masks)
    with pytest.raises(ValueError, match="masks"):
        homography_error_budget(gt_T, gt_T, planes, planes, K, masks[:1])


def test_homography_command_splits_a_checkpoints_error_on_the_test_sequence(tiny_world, trained_checkpoint, tmp_path, capsys):
    out = tmp_path / "budget.json"
    main(["homography", str(trained_checkpoint), f"data.root={tiny_world}", "data.num_workers=0", "progress=false",
          "--out", str(out)])
    saved = json.loads(out.read_text())
    seq = next(iter(saved))
    assert saved[seq]["pairs"] > 0 and saved[seq]["ours"]["mean_px"] > 0
    assert saved[seq]["true pose, our plane"]["mean_px"] < saved[seq]["ours"]["mean_px"]  # two steps: the pose is far off
    assert "true pose but our rotation" in capsys.readouterr().out


def test_homography_command_names_a_missing_checkpoint(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["homography", str(tmp_path / "none.ckpt")])
    assert "does not exist" in capsys.readouterr().err


def test_command_line_overrides_name_their_config_keys():
    from roadsfm.evaluation.runner import override_keys

    assert override_keys(["data.height=96", "+data.root=/w", "~callbacks.x", "camera_height=1.7"]) == {
        "data.height", "data.root", "callbacks.x", "camera_height"}


def yaw_drive(yaw_deg: float, n: int = 3, step: float = 1.0) -> np.ndarray:
    """Camera-to-world poses (n, 4, 4) of a drive turning by yaw_deg a frame (right for positive), a step a frame."""
    poses, heading, position = [], 0.0, np.zeros(3)
    for _ in range(n):
        T = np.eye(4)
        c, s = math.cos(heading), math.sin(heading)
        T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        T[:3, 3] = position
        poses.append(T)
        position = position + step * T[:3, 2]
        heading += math.radians(yaw_deg)
    return np.stack(poses)


def test_yawed_pose_turns_the_motion_by_the_offset_for_the_source_before_and_after():
    poses = yaw_drive(0.7)
    assert relative_yaw_deg(np.linalg.inv(poses[:1]) @ poses[1:2])[0] == pytest.approx(0.7)  # right is positive
    for fid in (-1, 1):
        T = torch.from_numpy(relative_transform(poses[1][None], poses[1 + fid][None])).float()  # T_{t->s}, t = 1
        assert motion_yaw_deg(T, fid).item() == pytest.approx(0.7, abs=1e-4)
        turned = yawed_pose(T, fid, -0.3)
        assert motion_yaw_deg(turned, fid).item() == pytest.approx(0.4, abs=1e-4)
        # camera s turns where it stands: its centre in the target's frame does not move
        centre = lambda X: (-X[0, :3, :3].T @ X[0, :3, 3])
        assert torch.allclose(centre(turned), centre(T), atol=1e-6)
    with pytest.raises(ValueError, match="frame_id 0"):
        motion_yaw_deg(T, 0)


class TrueMotionModel:
    """A RoadSfMModule's photometric loss, answering each batch with its GT depth and GT poses, their yaw
    turned by bias_deg a frame (a Pose-CNN that over-turns right by that much)."""

    def __init__(self, batches, bias_deg: float = 0.0):
        module = RoadSfMModule(DepthNet(num_layers=18), PoseNet(num_layers=18), None,
                               loss={"xi": 0, "road_depth": 0, "scale_mode": "none"})
        self.photometric_loss, self.photometric_identity = module.photometric_loss, module.photometric_identity
        self.answers = iter([
            (torch.stack([yawed_pose(b["pose_gt"][:, j], f, bias_deg) for j, f in ((1, -1), (2, 1))], dim=1),
             torch.where(b["depth_gt"] > 0, b["depth_gt"], torch.full_like(b["depth_gt"], SKY_DEPTH_M)))
            for b in batches])

    def __call__(self, images):
        T, depth = next(self.answers)
        return {"s_T_t": T, "depth": [depth]}


def test_yaw_diagnosis_of_the_truth_is_lowest_at_zero_and_finds_a_pose_cnns_bias(val_batches):
    offsets = [-0.8, -0.6, -0.4, -0.2, 0.0, 0.2, 0.4, 0.6, 0.8]
    exact = yaw_diagnosis(TrueMotionModel(val_batches), val_batches, [0, -1, 1], offsets)
    biased = yaw_diagnosis(TrueMotionModel(val_batches, bias_deg=0.4), val_batches, [0, -1, 1], offsets)
    groups = [g for g, r in exact["groups"].items() if r["pairs"]]
    assert exact["samples"] == 4 and sum(exact["groups"][g]["pairs"] for g in groups) >= 2
    for g in groups:
        truth, off = exact["groups"][g], biased["groups"][g]
        assert truth["pose_cnn_yaw_error_deg"] == pytest.approx(0.0, abs=1e-3)
        assert off["pose_cnn_yaw_error_deg"] == pytest.approx(0.4, abs=1e-3)
        for condition in ("predicted", "true pose", "true pose and depth"):
            assert abs(truth["landscape"][condition]["min_offset_deg"]) < 0.1, (g, condition)
        # the true pose does not depend on the Pose-CNN (up to the auto-mask's random 1e-5 tie-breaker and rounding)
        assert off["landscape"]["true pose"]["loss"] == pytest.approx(truth["landscape"]["true pose"]["loss"], abs=2e-6)
        # the biased pose's loss is the truth's, shifted: it is lowest where the bias is taken back
        assert off["landscape"]["predicted"]["min_offset_deg"] == pytest.approx(-0.4, abs=0.1)
        loss = truth["landscape"]["true pose and depth"]["loss"]
        assert loss[0] > loss[4] and loss[-1] > loss[4]


def test_yaw_diagnosis_needs_ground_truth_poses_and_leaves_the_true_depth_out_without_it(val_batches):
    batch = dict(val_batches[0])
    batch["has_depth_gt"] = torch.zeros_like(batch["has_depth_gt"])
    result = yaw_diagnosis(TrueMotionModel([batch]), [batch], [0, -1, 1], [0.0])
    assert all(set(r["landscape"]) == {"predicted", "true pose"} for r in result["groups"].values() if r["pairs"])
    batch["has_pose_gt"] = torch.zeros_like(batch["has_pose_gt"])
    with pytest.raises(ValueError, match="needs GT poses"):
        yaw_diagnosis(TrueMotionModel([batch]), [batch], [0, -1, 1], [0.0])


def test_plane_command_refuses_a_road_step_downsample_below_one(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["plane", str(tmp_path / "none.ckpt"), "--road-step-downsample", "0"])
    assert "--road-step-downsample must be at least 1" in capsys.readouterr().err
