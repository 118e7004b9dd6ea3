"""Specifications of roadsfm.losses.step_sweep: the road step sweep and its term E_t."""

from __future__ import annotations

import math

import pytest
import torch
from test_losses import H, ROAD_AXES, ROAD_HEIGHT, ROAD_MASK_DEPTH, ROAD_NORMAL, W, _camera, _pose, render_plane
from train_helpers import compose_config, tiny_overrides

from roadsfm.bench import make_batch
from roadsfm.geometry import invert_intrinsics, plane_depth, pose_vec_to_transform
from roadsfm.losses import road_forward, step_sweep_loss, sweep_grids, sweep_step_length
from roadsfm.losses.step_sweep import StepSweep
from roadsfm.module import LossSettings
from roadsfm.training import build_model

LENGTHS = [0.1 * k for k in range(25)]  # 0 to 2.4 m
OFFSETS = [0.25 * k for k in range(-4, 5)]  # -1 to +1 degree
STEP_M = 1.3  # the drive between the two frames: not on the grid, so the refinement is exercised


@pytest.fixture(scope="module")
def drive():
    """Target and previous frame of a textured road: the car drove STEP_M metres, 1 degree pitched down."""
    K = _camera()
    pitch = math.radians(1.0)
    world_T_s = _pose((pitch, 0.0, 0.0), (0.0, 0.0, -STEP_M))
    eye = torch.eye(4, dtype=torch.float64)[None]
    target = render_plane(K, eye, ROAD_NORMAL, ROAD_HEIGHT, ROAD_AXES).float()
    source = render_plane(K, world_T_s, ROAD_NORMAL, ROAD_HEIGHT, ROAD_AXES).float()
    depth = plane_depth(invert_intrinsics(K), ROAD_NORMAL, ROAD_HEIGHT, (H, W))
    s_T_t = torch.linalg.inv(world_T_s).float()
    return dict(K=K.float(), target=target, source=source, s_T_t=s_T_t, mask=(depth < ROAD_MASK_DEPTH).float(),
                normal=ROAD_NORMAL.float(), height=ROAD_HEIGHT.float())


def _sweep(drive, rotation, **kwargs):
    kwargs.setdefault("downsample", 1)
    direction = road_forward(drive["normal"], before=True)
    return sweep_step_length(drive["target"], drive["source"], drive["K"], rotation, direction, drive["normal"],
                             drive["height"], drive["mask"], LENGTHS, **kwargs)


def _turned(rotation: torch.Tensor, degrees: float) -> torch.Tensor:
    return _pose((0.0, math.radians(degrees), 0.0)).float()[:, :3, :3] @ rotation


def test_sweep_finds_the_driven_length_under_the_true_rotation(drive):
    sweep = _sweep(drive, drive["s_T_t"][:, :3, :3])
    assert bool(sweep.trusted.all())
    assert abs(float(sweep.best) - STEP_M) < 0.03  # well inside the 0.1 m grid step: the parabola refines it


def test_sweep_at_half_resolution_finds_the_driven_length(drive):
    sweep = _sweep(drive, drive["s_T_t"][:, :3, :3], downsample=2)
    assert abs(float(sweep.best) - STEP_M) < 0.05


def test_a_yaw_error_of_the_rotation_moves_the_length_unless_the_yaw_is_searched(drive):
    wrong = _turned(drive["s_T_t"][:, :3, :3], 0.75)  # the Pose-CNN's yaw three quarters of a degree off
    alone = _sweep(drive, wrong)
    searched = _sweep(drive, wrong, yaw_deg=OFFSETS)
    assert abs(float(alone.best) - STEP_M) > 0.06
    assert abs(float(searched.best) - STEP_M) < 0.03
    assert float(searched.cost.min()) < 0.5 * float(alone.cost.min())


def test_the_lowest_cost_is_at_the_best_length(drive):
    sweep = _sweep(drive, drive["s_T_t"][:, :3, :3])
    k = int(sweep.cost.argmin())
    assert abs(LENGTHS[k] - float(sweep.best)) <= 0.05 + 1e-6
    assert sweep.cost.shape == (1, len(LENGTHS))


def test_a_road_without_texture_is_not_trusted(drive):
    flat = torch.full_like(drive["target"], 0.5)
    direction = road_forward(drive["normal"], before=True)
    sweep = sweep_step_length(flat, flat, drive["K"], drive["s_T_t"][:, :3, :3], direction, drive["normal"],
                              drive["height"], drive["mask"], LENGTHS, downsample=1)
    assert not bool(sweep.trusted.any())


def test_a_sample_without_road_pixels_is_not_trusted(drive):
    direction = road_forward(drive["normal"], before=True)
    sweep = sweep_step_length(drive["target"], drive["source"], drive["K"], drive["s_T_t"][:, :3, :3], direction,
                              drive["normal"], drive["height"], torch.zeros_like(drive["mask"]), LENGTHS, downsample=1)
    assert float(sweep.pixels) == 0 and not bool(sweep.trusted.any())


def test_a_minimum_at_the_end_of_the_grid_is_not_trusted(drive):
    short = [0.05 * k for k in range(9)]  # 0 to 0.4 m: the true 1.3 m lies beyond it
    direction = road_forward(drive["normal"], before=True)
    sweep = sweep_step_length(drive["target"], drive["source"], drive["K"], drive["s_T_t"][:, :3, :3], direction,
                              drive["normal"], drive["height"], drive["mask"], short, downsample=1)
    assert int(sweep.cost.argmin()) == len(short) - 1 and not bool(sweep.trusted.any())


def test_road_forward_is_the_optical_axis_on_a_level_road_and_lies_in_a_tilted_one():
    level = torch.tensor([[0.0, -1.0, 0.0]])
    assert torch.allclose(road_forward(level, before=False), torch.tensor([[0.0, 0.0, -1.0]]))
    assert torch.allclose(road_forward(level, before=True), torch.tensor([[0.0, 0.0, 1.0]]))
    tilted = torch.nn.functional.normalize(torch.tensor([[0.02, -1.0, 0.05]]), dim=1)
    forward = road_forward(tilted, before=True)
    assert abs(float((forward * tilted).sum())) < 1e-6 and torch.isclose(forward.norm(), torch.tensor(1.0))
    assert float(forward[0, 2]) > 0.99


def _transforms(translations) -> torch.Tensor:
    t = torch.tensor(translations, requires_grad=True)
    T = torch.eye(4).repeat(len(translations), 1, 1)
    T[:, :3, 3] = t
    return t, T


def test_step_sweep_loss_trains_the_step_along_the_road_of_trusted_samples_only():
    t, T = _transforms([[0.0, 0.0, -1.0], [0.0, 0.0, -0.5]])
    forward = torch.tensor([[0.0, 0.0, -1.0]]).repeat(2, 1)  # later sources: frame t's points come nearer
    sweep = StepSweep(best=torch.tensor([1.2, 2.0]), cost=torch.zeros(2, 3), pixels=torch.full((2,), 500.0),
                      trusted=torch.tensor([True, False]))
    loss = step_sweep_loss(T, sweep, forward, source_before_target=False)
    assert torch.isclose(loss, torch.tensor(0.2))
    loss.backward()
    assert torch.allclose(t.grad[0], torch.tensor([0.0, 0.0, 1.0]))  # descending lengthens the step towards 1.2 m
    assert t.grad[1].abs().max() == 0


def test_step_sweep_loss_turns_a_backward_step_forward():
    # a length has no sign: |t| would be 1.0, "right" for a best length of 1 m, with the car driving backwards
    t, T = _transforms([[0.0, 0.0, 1.0]])
    forward = torch.tensor([[0.0, 0.0, -1.0]])
    sweep = StepSweep(torch.tensor([1.0]), torch.zeros(1, 3), torch.full((1,), 500.0), torch.tensor([True]))
    loss = step_sweep_loss(T, sweep, forward, source_before_target=False)
    assert torch.isclose(loss, torch.tensor(2.0))
    loss.backward()
    assert float(t.grad[0, 2]) > 0  # descending moves t_z towards -1 m


def test_step_sweep_loss_ignores_the_translation_across_the_road():
    t, T = _transforms([[0.3, -0.05, -1.0]])
    forward = torch.tensor([[0.0, 0.0, -1.0]])
    sweep = StepSweep(torch.tensor([1.0]), torch.zeros(1, 3), torch.full((1,), 500.0), torch.tensor([True]))
    assert float(step_sweep_loss(T, sweep, forward, source_before_target=False)) == pytest.approx(0.0, abs=1e-7)


@pytest.mark.parametrize("before", [True, False])
def test_step_sweep_loss_gives_t_dot_r_u_and_no_gradient_to_the_pose_cnns_rotation(before):
    # the Pose-CNN's raw output [R_n | t_n] (a 1.1 deg yaw, a lateral step); s_T_t is its inverse for a later source
    axis_angle = torch.tensor([[0.001, 0.02, 0.002]], requires_grad=True)
    translation = torch.tensor([[0.05, 0.01, -0.9]], requires_grad=True)
    T = pose_vec_to_transform(axis_angle, translation, invert=not before)
    forward = torch.tensor([[0.0, 0.0, -1.0 if not before else 1.0]])
    sweep = StepSweep(torch.tensor([0.7]), torch.zeros(1, 3), torch.full((1,), 500.0), torch.tensor([True]))
    loss = step_sweep_loss(T, sweep, forward, source_before_target=before)
    along = float((T[0, :3, 3] * (T[0, :3, :3] @ forward[0])).sum())
    assert float(loss) == pytest.approx(abs(along - 0.7), abs=1e-6)
    loss.backward()
    assert axis_angle.grad.abs().max() < 1e-6  # through the inverse, t . sg(R) u would give the yaw 0.05 here
    assert translation.grad.abs().max() > 0.9


def test_step_sweep_loss_without_a_trusted_sample_is_a_zero_that_carries_gradient():
    t, T = _transforms([[0.0, 0.0, -1.0]])
    sweep = StepSweep(torch.tensor([1.5]), torch.zeros(1, 3), torch.zeros(1), torch.tensor([False]))
    loss = step_sweep_loss(T, sweep, torch.tensor([[0.0, 0.0, -1.0]]), source_before_target=False)
    assert loss == 0 and loss.requires_grad


@pytest.mark.parametrize(
    "args, option",
    [
        ((0.0, 0.1, 1.0, 0.25), "step_sweep_max_m"),
        ((3.0, -0.1, 1.0, 0.25), "step_sweep_resolution_m"),
        ((3.0, 0.001, 1.0, 0.25), "step_sweep_max_m / loss.step_sweep_resolution_m"),
        ((3.0, 0.1, -1.0, 0.25), "step_sweep_rotation_deg"),
        ((3.0, 0.1, 1.0, float("nan")), "step_sweep_rotation_resolution_deg"),
        ((3.0, 0.1, 0.1, 0.25), "step_sweep_rotation_deg / loss.step_sweep_rotation_resolution_deg"),
    ],
)
def test_sweep_grids_name_the_option_out_of_range(args, option):
    with pytest.raises(ValueError, match=f"loss.{option}"):
        sweep_grids(*args)


def test_sweep_grids_span_zero_to_the_maximum_and_the_offsets_symmetrically():
    lengths, offsets = sweep_grids(3.0, 0.1, 1.0, 0.25)
    assert len(lengths) == 31 and lengths[0] == 0 and math.isclose(lengths[-1], 3.0)
    assert offsets == [-1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 1.0]
    assert sweep_grids(3.0, 0.1, 0.0, 0.25)[1] is None


def test_loss_settings_refuse_a_negative_step_sweep_weight():
    with pytest.raises(ValueError, match="loss.step_sweep must be"):
        LossSettings(step_sweep=-0.1)


@pytest.mark.parametrize("value", [0, 1.5, True])
def test_loss_settings_refuse_a_step_sweep_downsample_that_is_not_a_whole_factor(value):
    with pytest.raises(ValueError, match="loss.step_sweep_downsample must be an integer >= 1"):
        LossSettings(step_sweep_downsample=value)


def test_the_step_sweep_term_trains_the_pose_cnn_alone(tiny_world, tmp_path, monkeypatch):
    # every sample's sweep trusted, with a best length of 2 m: which networks does E_t reach?
    def sweep_saying_two_metres(target, *args, **kwargs):
        b = target.shape[0]
        return StepSweep(torch.full((b,), 2.0), torch.zeros(b, 3), torch.full((b,), 500.0),
                         torch.ones(b, dtype=torch.bool))

    monkeypatch.setattr("roadsfm.module.sweep_step_length", sweep_saying_two_metres)
    model = build_model(compose_config("train", tiny_overrides(tiny_world) + ["loss.step_sweep=0.5"], tmp_path))
    batch = make_batch(2, 64, 160)
    out = model(batch["image"])
    terms = model.compute_losses(batch, out)
    along = -out["s_T_t"][:, :, 2, 3] * torch.tensor([-1.0, 1.0])  # frame_ids [0, -1, 1]: +z to t-1, -z to t+1
    assert float(terms["step_sweep"]) == pytest.approx(float((along - 2.0).abs().mean()), rel=1e-3)
    assert float(terms["step_sweep_trusted"]) == 1.0
    model.zero_grad()
    (terms["step_sweep"] + 0.0 * terms["total"]).backward()
    grads = {name: sum(float(p.grad.abs().sum()) for p in net.parameters() if p.grad is not None)
             for name, net in (("depth", model.depth_net), ("pose", model.pose_net), ("ground", model.ground_net))}
    assert grads["pose"] > 0
    assert grads["depth"] == 0 and grads["ground"] == 0


def test_the_module_adds_the_weighted_step_sweep_to_the_total(tiny_world, tmp_path):
    model = build_model(compose_config("train", tiny_overrides(tiny_world) + ["loss.step_sweep=0.5"], tmp_path))
    without = build_model(compose_config("train", tiny_overrides(tiny_world), tmp_path / "without"))
    without.load_state_dict(model.state_dict())
    batch = make_batch(2, 64, 160)
    with torch.no_grad():
        terms, base = (m.compute_losses(batch, m(batch["image"])) for m in (model, without))
    assert "step_sweep" not in base
    assert float(terms["total"]) == pytest.approx(float(base["total"] + 0.5 * terms["step_sweep"]), rel=1e-6)


def test_the_paper_loss_has_no_step_sweep(tiny_world, tmp_path):
    assert compose_config("train", tiny_overrides(tiny_world) + ["loss=paper"], tmp_path).loss.step_sweep == 0.0


def test_without_a_ground_cnn_the_step_sweep_is_refused(tiny_world, tmp_path):
    overrides = ["experiment=monodepth2", "loss.step_sweep=0.5"]
    with pytest.raises(Exception, match=r"loss.step_sweep=0, .*step_sweep=0.5"):  # Hydra wraps the ValueError
        build_model(compose_config("train", tiny_overrides(tiny_world) + overrides, tmp_path))
