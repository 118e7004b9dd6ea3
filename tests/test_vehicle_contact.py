"""Specifications of the vehicle contact ceiling E_c (roadsfm.losses.vehicle_contact), its data and its wiring."""

from __future__ import annotations

import json
import math

import hydra
import numpy as np
import pytest
import torch

from roadsfm.bench import make_batch
from roadsfm.data.io import read_depth_png, read_mask
from roadsfm.geometry import invert_intrinsics, kitti_like_intrinsics
from roadsfm.losses import contact_ceiling, vehicle_contact_loss
from roadsfm.module import LossSettings
from roadsfm.training import build_model
from train_helpers import compose_config, tiny_overrides

H, W = 96, 320
CAMERA_HEIGHT = 1.65
NORMAL = torch.tensor([[0.0, -1.0, 0.0]])
HEIGHT = torch.tensor([CAMERA_HEIGHT])


def _K() -> torch.Tensor:
    return torch.as_tensor(kitti_like_intrinsics(W, H), dtype=torch.float32)[None]


def _car(mask: torch.Tensor, depth: torch.Tensor, z: float, bottom: float, top: float, cols: slice) -> None:
    """Paint a vertical face at depth z between heights bottom..top (m above a level road under a level
    camera) into mask and depth, over the columns cols; nearer faces painted first stay in front."""
    K = _K()[0]
    rows = torch.arange(H, dtype=torch.float32)
    y = (rows - K[1, 2]) / K[1, 1] * z  # camera y (down) of each row's ray at depth z
    face = (y >= CAMERA_HEIGHT - top) & (y <= CAMERA_HEIGHT - bottom)
    region = torch.zeros(H, W, dtype=torch.bool)
    region[:, cols] = face[:, None]
    free = depth[0, 0] == 0
    mask[0, 0][region & free] = 1.0
    depth[0, 0][region & free] = z


def _scene(stacked: bool = False):
    mask, depth = torch.zeros(1, 1, H, W), torch.zeros(1, 1, H, W)
    _car(mask, depth, 10.0, 0.25, 1.55, slice(140, 180))  # a car 10 m ahead: body 0.25 m off the road, roof 1.55 m
    if stacked:
        _car(mask, depth, 25.0, 0.25, 1.55, slice(130, 190))  # a farther car, seen over the near one's roof
    return mask, torch.where(depth > 0, depth, torch.full_like(depth, 60.0))


def test_ceiling_is_where_the_lowest_vehicle_pixel_meets_the_road():
    mask, depth = _scene()
    ceiling, bounded = contact_ceiling(mask, NORMAL, HEIGHT, invert_intrinsics(_K()))
    K = _K()[0]
    lowest = int(torch.nonzero(mask[0, 0, :, 160])[:, 0].max())
    expected = CAMERA_HEIGHT * float(K[1, 1]) / (lowest - float(K[1, 2]))  # level plane: z = h f_y / (v - c_y)
    assert float(ceiling[0, 0, 0, 160]) == pytest.approx(expected, rel=1e-4)
    assert 10.0 < expected < 10.0 * CAMERA_HEIGHT / (CAMERA_HEIGHT - 0.25) * 1.05  # beyond the car, by its clearance
    assert bool(torch.isinf(ceiling[0, 0, :, :140]).all())  # no vehicle in those columns
    assert bool((bounded <= (mask > 0)).all())
    # at depth G_b the 1.3 m face spans about 1.53 m, so its top rows lie above max_height_m (1.4) and are not bounded
    rows = torch.nonzero(mask[0, 0, :, 160])[:, 0]
    kept = torch.nonzero(bounded[0, 0, :, 160])[:, 0]
    assert kept.max() == rows.max() and rows.min() < kept.min() and len(kept) >= 0.8 * len(rows)


def test_true_depths_cost_nothing_and_a_car_put_too_far_costs_log_of_its_excess():
    mask, depth = _scene()
    inv_K = invert_intrinsics(_K())
    out = vehicle_contact_loss(depth, NORMAL, HEIGHT, inv_K, mask)
    assert float(out.loss) == 0.0 and float(out.weight.sum()) > 100
    far = torch.where(mask > 0, 2.0 * depth, depth)  # the moving car's failure: twice as far
    out = vehicle_contact_loss(far, NORMAL, HEIGHT, inv_K, mask)
    g = float(out.ceiling[0, 0, 0, 160])
    assert float(out.loss) == pytest.approx(math.log(20.0 / g), rel=1e-4)


def test_a_farther_car_seen_over_a_nearer_roof_is_not_bounded_by_the_nearer_contact():
    mask, depth = _scene(stacked=True)
    out = vehicle_contact_loss(depth, NORMAL, HEIGHT, invert_intrinsics(_K()), mask)
    far_car = (depth == 25.0) & (mask > 0)
    assert bool(far_car[..., 140:180].any())  # the far car shows over the near one in these columns
    assert float(out.weight[..., 140:180][far_car[..., 140:180]].sum()) == 0.0  # above the window of the near contact
    assert float(out.weight[..., 130:140][far_car[..., 130:140]].sum()) > 0  # its own columns: its own contact
    assert float(out.loss) == pytest.approx(0.0, abs=1e-6)


def test_the_term_trains_the_depth_only_and_drops_invalid_samples():
    mask, depth = _scene()
    far = torch.where(mask > 0, 2.0 * depth, depth).requires_grad_(True)
    normal, height = NORMAL.clone().requires_grad_(True), HEIGHT.clone().requires_grad_(True)
    out = vehicle_contact_loss(far, normal, height, invert_intrinsics(_K()), mask)
    out.loss.backward()
    assert normal.grad is None and height.grad is None  # the plane is a detached target: cars cannot tilt the road
    assert bool((far.grad[out.weight > 0] > 0).all()) and bool((far.grad[out.weight == 0] == 0).all())
    dropped = vehicle_contact_loss(far, NORMAL, HEIGHT, invert_intrinsics(_K()), mask, sample_valid=torch.tensor([False]))
    assert float(dropped.loss.detach()) == 0.0 and dropped.loss.requires_grad


def test_under_bf16_autocast_it_runs_in_float32():
    mask, depth = _scene()
    far = torch.where(mask > 0, 1.5 * depth, depth)
    ref = vehicle_contact_loss(far, NORMAL, HEIGHT, invert_intrinsics(_K()), mask).loss
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = vehicle_contact_loss(far.bfloat16(), NORMAL, HEIGHT, invert_intrinsics(_K()), mask).loss
    assert out.dtype == torch.float32 and float(out) == pytest.approx(float(ref), rel=1e-2)


@pytest.mark.parametrize("kwargs, name", [
    ({"depth": torch.ones(1, 2, H, W)}, "depth"),
    ({"normal": torch.ones(2, 3)}, "normal"),
    ({"height": torch.ones(2)}, "height"),
    ({"inv_K": torch.eye(3)}, "inv_K"),
    ({"vehicle_mask": torch.ones(1, 1, H, W - 1)}, "vehicle_mask"),
    ({"sample_valid": torch.ones(2, dtype=torch.bool)}, "sample_valid"),
    ({"max_height_m": 0.0}, "max_height_m"),
    ({"max_plane_depth": -1.0}, "max_plane_depth"),
])
def test_bad_arguments_name_the_argument(kwargs, name):
    mask, depth = _scene()
    args = {"depth": depth, "normal": NORMAL, "height": HEIGHT, "inv_K": invert_intrinsics(_K()), "vehicle_mask": mask}
    with pytest.raises(ValueError, match=name):
        vehicle_contact_loss(**{**args, **kwargs})


@pytest.mark.parametrize("option", ["vehicle_contact_max_height_m", "vehicle_contact_max_m"])
def test_bad_loss_options_are_named(option):
    with pytest.raises(ValueError, match=f"loss.{option} must be > 0"):
        LossSettings.from_mapping({option: 0.0})
    with pytest.raises(ValueError, match="loss.vehicle_contact must be a finite number"):
        LossSettings.from_mapping({"vehicle_contact": -0.1})


def test_the_worlds_cars_lie_under_their_ceiling(tiny_world):
    """The premise, on the synthetic world's GT: a car is no farther than where the ray of its column's lowest
    pixel meets the true road plane. Measured at 160x64: 97 % of the bounded pixels within 2 % (the rest a
    farther car over a low roof, or a cabin top); at 640x192 on the default world 99.4 %, median D / G_b 0.82."""
    meta = json.loads((tiny_world / "world.json").read_text())
    inv_K = torch.linalg.inv(torch.tensor(meta["K"], dtype=torch.float32))[None]
    ratios, vehicle, bounded = [], 0, 0
    for seq in sorted((tiny_world / "odometry" / "sequences").iterdir()):
        planes = np.loadtxt(seq / "planes_2.txt").reshape(-1, 4)
        for path in sorted((seq / "vehicle_2").iterdir())[::3]:
            mask = torch.from_numpy(read_mask(path))[None, None].float()
            depth = torch.from_numpy(read_depth_png(seq / "depth_2" / path.name))[None, None]
            plane = torch.tensor(planes[int(path.stem)], dtype=torch.float32)
            ceiling, inside = contact_ceiling(mask, plane[None, :3], plane[None, 3], inv_K)
            keep = inside & (depth > 0)
            ratios.append((depth[keep] / ceiling[keep]).numpy())
            vehicle, bounded = vehicle + int(mask.sum()), bounded + int(inside.sum())
    ratios = np.concatenate(ratios)
    assert len(ratios) > 1000 and bounded > 0.8 * vehicle
    assert (ratios <= 1.02).mean() > 0.95 and 0.5 < np.median(ratios) < 0.95


def test_training_batches_carry_vehicle_masks_when_the_term_is_on(tiny_world, tmp_path):
    cfg = compose_config("train", tiny_overrides(tiny_world) + ["loss.vehicle_contact=0.5"], tmp_path / "on")
    assert cfg.data.vehicle_masks is True
    datamodule = hydra.utils.instantiate(cfg.data)
    datamodule.setup("fit")
    batch = next(iter(datamodule.train_dataloader()))
    assert batch["vehicle_mask"].shape == batch["road_mask"].shape and bool(batch["vehicle_mask_valid"].all())
    assert set(batch["vehicle_mask"].unique().tolist()) <= {0.0, 1.0}
    assert not (batch["vehicle_mask"].bool() & batch["road_mask"].bool()).any()
    off = compose_config("train", tiny_overrides(tiny_world), tmp_path / "off")
    assert off.data.vehicle_masks is False
    assert compose_config("train", ["loss=paper"], tmp_path / "paper").loss.vehicle_contact == 0.0


def test_a_flipped_sample_flips_its_vehicle_mask(tiny_world):
    from roadsfm.data.datamodule import SYNTHETIC_SPLIT
    from roadsfm.data.dataset import KittiOdometryDataset
    from roadsfm.data.splits import read_split_file
    from roadsfm.data.masks import MaskRule

    entries = read_split_file(tiny_world / "splits" / SYNTHETIC_SPLIT / "train_files.txt")[:6]
    args = dict(frame_ids=[0, -1, 1], vehicle_rule=MaskRule(folder="vehicle_{cam}"), color_augment=False)
    plain = KittiOdometryDataset(tiny_world / "odometry", entries, 64, 160, **args)
    augmented = KittiOdometryDataset(tiny_world / "odometry", entries, 64, 160, train=True, **args)
    flipped = [i for i in range(len(entries)) if bool(augmented[i]["flipped"])]
    assert flipped
    for i in flipped:
        assert torch.equal(augmented[i]["vehicle_mask"], plain[i]["vehicle_mask"].flip(-1))
        assert torch.equal(augmented[i]["road_mask"], plain[i]["road_mask"].flip(-1))


def test_missing_vehicle_masks_are_named_with_the_way_to_write_them(tiny_world):
    from roadsfm.data.datamodule import SYNTHETIC_SPLIT
    from roadsfm.data.dataset import KittiOdometryDataset
    from roadsfm.data.io import MissingFileError
    from roadsfm.data.splits import read_split_file
    from roadsfm.data.masks import MaskRule

    entries = read_split_file(tiny_world / "splits" / SYNTHETIC_SPLIT / "train_files.txt")[:3]
    rule = MaskRule(folder="cars_{cam}")
    with pytest.raises(MissingFileError, match=r"3 of 3 vehicle masks are missing, e\.g\. .*cars_2.*segment --vehicles"):
        KittiOdometryDataset(tiny_world / "odometry", entries, 64, 160, vehicle_rule=rule)
    lenient = KittiOdometryDataset(tiny_world / "odometry", entries, 64, 160, vehicle_rule=rule, missing_mask="skip_homography")
    sample = lenient[0]
    assert not bool(sample["vehicle_mask_valid"]) and float(sample["vehicle_mask"].sum()) == 0.0


def test_module_adds_the_weighted_term_and_needs_the_masks(tiny_world, tmp_path):
    cfg = compose_config("train", tiny_overrides(tiny_world) + ["loss.vehicle_contact=0.5"], tmp_path)
    model = build_model(cfg)
    batch = make_batch(2, 64, 160)
    batch["vehicle_mask"] = torch.zeros(2, 1, 64, 160)
    batch["vehicle_mask"][:, :, 30:44, 60:90] = 1.0
    batch["vehicle_mask_valid"] = torch.tensor([True, True])
    with torch.no_grad():
        out = model(batch["image"])
        out["raw_depth"][0].fill_(80.0)  # every car far beyond the road under it
        terms = model.compute_losses(batch, out)
    s = model.loss_settings
    assert float(terms["vehicle_contact"]) > 0.5
    base = s.mu * terms["photometric"] + s.smoothness * terms["smoothness"] + s.xi * terms["homography"]
    base = base + s.road_depth * terms["road_depth"] + s.vertical * terms.get("vertical", 0.0)
    assert float(terms["total"]) == pytest.approx(float(base + 0.5 * terms["vehicle_contact"]), rel=1e-5)
    del batch["vehicle_mask"]
    with pytest.raises(ValueError, match="data.vehicle_masks=true"):
        model.compute_losses(batch, out)
    ablation = compose_config("train", tiny_overrides(tiny_world) + ["experiment=monodepth2", "loss.vehicle_contact=0.1"],
                              tmp_path / "md2")
    with pytest.raises(Exception, match=r"loss\.vehicle_contact=0"):
        build_model(ablation)
