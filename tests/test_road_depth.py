"""Specifications of the road depth-plane consistency E_r (roadsfm.losses.road_depth) and its wiring."""

from __future__ import annotations

import math

import pytest
import torch

from roadsfm.bench import make_batch
from roadsfm.geometry import invert_intrinsics, kitti_like_intrinsics, plane_depth, tilt_normals
from roadsfm.losses import road_depth_loss
from roadsfm.module import LossSettings
from roadsfm.training import build_model
from train_helpers import compose_config, tiny_overrides

H, W = 48, 160
NORMAL = torch.tensor([[0.0, -1.0, 0.0]])
HEIGHT = torch.tensor([1.65])


def _inv_K(batch: int = 1) -> torch.Tensor:
    K = torch.as_tensor(kitti_like_intrinsics(W, H), dtype=torch.float32).expand(batch, 3, 3).clone()
    return invert_intrinsics(K)


def _road(normal=NORMAL, height=HEIGHT):
    """Depth of the plane seen through every pixel (inf above the horizon) and the mask of pixels below it."""
    depth = plane_depth(_inv_K(normal.shape[0]), normal, height, (H, W))
    mask = torch.isfinite(depth).float()
    return torch.where(torch.isfinite(depth), depth, torch.full_like(depth, 100.0)), mask


def test_depth_of_the_plane_itself_gives_zero():
    depth, mask = _road()
    out = road_depth_loss(depth, NORMAL, HEIGHT, _inv_K(), mask)
    assert float(out.loss) == pytest.approx(0.0, abs=1e-6)
    assert float(out.num_pixels) > 0.3 * H * W  # the lower half of the image and more, up to 30 m... 40 m


@pytest.mark.parametrize("denominator", [0.0, 1e-30, -1e-30])
def test_a_pixel_row_on_the_horizon_gives_the_plane_a_finite_gradient(denominator):
    # K's principal row on a pixel centre: for a level plane the rays of that row are parallel to it
    # (N^T K^-1 p = 0), or as near as float32 rounding puts them. Their plane depth is a miss (inf, left
    # out), and the loss's gradient for the plane must stay finite: a masked 0 times h / 0^2 was NaN,
    # which Adam wrote into the Ground-CNN's weights in a real run (BENCHMARKS.md, issue 9 D).
    K = torch.tensor([[[100.0, 0.0, 79.5], [0.0, 100.0, 20.0], [0.0, 0.0, 1.0]]])
    inv_K = torch.linalg.inv(K)
    normal = torch.tensor([[0.0, -1.0, denominator]], requires_grad=True)  # N_z: the horizon row's N^T K^-1 p
    height = torch.tensor([1.65], requires_grad=True)
    induced = plane_depth(inv_K, normal, height, (H, W))
    assert bool(torch.isinf(induced[0, 0, 20]).all())  # the horizon row misses the plane
    assert bool(torch.isinf(induced[0, 0, :20]).all()) and bool(torch.isfinite(induced[0, 0, 21:]).all())
    depth = torch.where(torch.isfinite(induced), 1.1 * induced, torch.full_like(induced, 100.0)).detach()
    out = road_depth_loss(depth, normal, height, inv_K, torch.ones(1, 1, H, W))
    out.loss.backward()
    assert float(out.loss) == pytest.approx(math.log(1.1), rel=1e-4)
    assert bool(torch.isfinite(normal.grad).all()) and bool(torch.isfinite(height.grad).all())
    assert float(height.grad) == pytest.approx(-1.0 / 1.65, rel=1e-4)  # d/dh of log(1.1 G) - log G(h) ... = -1/h


def test_depth_ten_percent_too_far_gives_log_one_point_one():
    depth, mask = _road()
    out = road_depth_loss(1.1 * depth, NORMAL, HEIGHT, _inv_K(), mask)
    assert float(out.loss) == pytest.approx(math.log(1.1), rel=1e-4)


def test_residual_is_the_same_in_network_units_and_in_metres():
    # s = h_c / h_t: (D, h_t) and (s D, h_c) are the same constraint, so the scale step cannot dodge it
    depth, mask = _road()
    net_depth, net_height = 0.37 * depth * 1.1, 0.37 * HEIGHT
    a = road_depth_loss(net_depth, NORMAL, net_height, _inv_K(), mask).loss
    b = road_depth_loss(net_depth * (HEIGHT / net_height), NORMAL, HEIGHT, _inv_K(), mask).loss
    assert float(a) == pytest.approx(float(b), rel=1e-5)
    assert float(a) == pytest.approx(math.log(1.1), rel=1e-4)


@pytest.mark.parametrize("tilt", ["pitch", "roll"])
def test_loss_over_tilts_of_the_plane_is_lowest_at_the_plane_the_depth_lies_on(tilt):
    true_normal = tilt_normals(NORMAL, 0.8, tilt)
    depth, mask = _road(true_normal)
    offsets = [-1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5]
    losses = [float(road_depth_loss(depth, tilt_normals(true_normal, o, tilt), HEIGHT, _inv_K(), mask).loss) for o in offsets]
    best = offsets[losses.index(min(losses))]
    assert best == 0.0
    assert losses[0] > losses[1] > losses[2] > losses[3] < losses[4] < losses[5] < losses[6]
    assert min(losses[2], losses[4]) > 0.01  # half a degree is seen: at least 1 % of relative depth


def test_a_longer_scale_cannot_be_traded_for_a_tilted_plane():
    # the homography's valley: translation (and depth) 14 % too long with the plane tilted forward by 1 deg
    depth, mask = _road()
    valley = road_depth_loss(1.14 * depth, tilt_normals(NORMAL, 1.0, "pitch"), HEIGHT, _inv_K(), mask).loss
    assert float(valley) > 0.05


def test_pixels_above_the_horizon_or_beyond_the_range_are_left_out():
    depth, _ = _road()
    everything = torch.ones(1, 1, H, W)
    out = road_depth_loss(depth, NORMAL, HEIGHT, _inv_K(), everything, max_plane_depth=20.0)
    induced = plane_depth(_inv_K(), NORMAL, HEIGHT, (H, W))
    expected = (torch.isfinite(induced) & (induced <= 20.0)).float()
    assert torch.equal(out.weight, expected)
    assert float(out.loss) == pytest.approx(0.0, abs=1e-6)


def test_an_invalid_sample_is_dropped():
    depth, mask = _road()
    depth2 = torch.cat([depth, 2.0 * depth])
    out = road_depth_loss(depth2, NORMAL.repeat(2, 1), HEIGHT.repeat(2), _inv_K(2), mask.repeat(2, 1, 1, 1),
                          sample_valid=torch.tensor([True, False]))
    assert float(out.loss) == pytest.approx(0.0, abs=1e-6)
    assert float(out.weight[1].sum()) == 0.0


def test_no_road_pixel_gives_a_reported_zero_that_carries_gradient():
    depth, _ = _road()
    depth = depth.clone().requires_grad_(True)
    out = road_depth_loss(depth, NORMAL, HEIGHT, _inv_K(), torch.zeros(1, 1, H, W))
    out.loss.backward()
    assert float(out.loss.detach()) == 0.0 and float(out.num_pixels) == 0.0 and depth.grad is not None


@pytest.mark.parametrize(("routing", "depth_grad", "normal_grad", "height_grad"),
                         [("both", True, True, True), ("plane", False, True, True), ("depth", True, False, False)])
def test_routing_decides_which_network_the_term_trains(routing, depth_grad, normal_grad, height_grad):
    depth, mask = _road()
    depth = (1.1 * depth).requires_grad_(True)
    normal = tilt_normals(NORMAL, 0.5, "pitch").requires_grad_(True)
    height = HEIGHT.clone().requires_grad_(True)
    road_depth_loss(depth, normal, height, _inv_K(), mask, routing=routing).loss.backward()
    assert (depth.grad is not None and float(depth.grad.abs().sum()) > 0) == depth_grad
    assert (height.grad is not None and float(height.grad.abs().sum()) > 1e-7) == height_grad
    assert (normal.grad is not None and float(normal.grad.abs().sum()) > 0) == normal_grad


def test_gradient_moves_the_height_towards_the_depths_plane():
    depth, mask = _road()
    height = torch.tensor([1.5], requires_grad=True)  # the depth says 1.65 m
    road_depth_loss(depth, NORMAL, height, _inv_K(), mask, routing="plane").loss.backward()
    assert float(height.grad) < 0  # a step against the gradient raises h towards 1.65


def test_runs_in_float32_under_bf16_autocast():
    depth, mask = _road()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = road_depth_loss(1.01 * depth, NORMAL, HEIGHT, _inv_K(), mask)
    assert out.loss.dtype == torch.float32
    assert float(out.loss) == pytest.approx(math.log(1.01), rel=1e-3)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [({"normal": torch.zeros(1, 2)}, "normal"), ({"height": torch.ones(2)}, "height"),
     ({"road_mask": torch.ones(1, 1, H, W + 1)}, "road_mask"), ({"routing": "pose"}, "routing"),
     ({"max_plane_depth": 0.0}, "max_plane_depth")],
)
def test_bad_arguments_name_the_argument(kwargs, name):
    depth, mask = _road()
    args = {"depth": depth, "normal": NORMAL, "height": HEIGHT, "inv_K": _inv_K(), "road_mask": mask} | kwargs
    with pytest.raises(ValueError, match=name):
        road_depth_loss(**args)


@pytest.mark.parametrize(
    ("option", "message"),
    [({"road_depth": -1.0}, "loss.road_depth must be"), ({"road_depth_routing": "x"}, "loss.road_depth_routing must be"),
     ({"road_depth_ramp_steps": -3}, "loss.road_depth_ramp_steps must be"), ({"road_depth_max_m": 0}, "loss.road_depth_max_m")],
)
def test_bad_loss_options_are_named(option, message):
    with pytest.raises(ValueError, match=message):
        LossSettings.from_mapping(option)


def test_paper_loss_config_is_the_papers_energy_and_the_default_adds_the_term(tmp_path):
    paper = compose_config("train", ["loss=paper"], tmp_path / "paper")
    default = compose_config("train", [], tmp_path / "default")
    assert paper.loss.road_depth == 0.0 and default.loss.road_depth == 0.1
    assert default.loss.road_depth_routing == "both"
    strip = ("road_depth", "vertical")  # the vertical-structure term: tests/test_verticals.py
    assert {k: v for k, v in paper.loss.items() if k not in strip} == {k: v for k, v in default.loss.items() if k not in strip}


def test_module_adds_the_weighted_term_to_the_total_and_ramps_it(tiny_world, tmp_path, monkeypatch):
    cfg = compose_config("train", tiny_overrides(tiny_world) + ["loss.road_depth=0.5", "loss.road_depth_ramp_steps=10"], tmp_path)
    model = build_model(cfg)
    batch = make_batch(2, 64, 160)
    batch["road_mask"][:, :, 40:] = 1.0
    with torch.no_grad():
        out = model(batch["image"])
        terms = model.compute_losses(batch, out)
    s = model.loss_settings
    assert float(terms["road_depth"]) > 0
    base = s.mu * terms["photometric"] + s.smoothness * terms["smoothness"] + s.xi * terms["homography"]
    assert float(terms["total"]) == pytest.approx(float(base), rel=1e-6)  # step 0 of a 10-step ramp: weight 0
    monkeypatch.setattr(type(model), "global_step", property(lambda self: 4))
    assert model.road_depth_weight == pytest.approx(0.2)
    with torch.no_grad():
        terms = model.compute_losses(batch, out)
    assert float(terms["total"]) == pytest.approx(float(base + 0.2 * terms["road_depth"]), rel=1e-6)
    monkeypatch.setattr(type(model), "global_step", property(lambda self: 25))
    assert model.road_depth_weight == pytest.approx(0.5)


def test_ablation_without_a_ground_cnn_refuses_the_term(tiny_world, tmp_path):
    cfg = compose_config("train", tiny_overrides(tiny_world) + ["experiment=monodepth2", "loss.road_depth=0.1"], tmp_path)
    with pytest.raises(Exception, match=r"loss\.road_depth=0"):
        build_model(cfg)
