"""The Ground-CNN under flip augmentation (model.ground_unflipped): flipped samples are mirrored back for it."""

from __future__ import annotations

import math

import pytest
import torch

from roadsfm.models import DepthNet, GroundNet, PoseNet
from roadsfm.module import RoadSfMModule

ROLL = 1  # the roll residual ds of GroundNet's head output (dr, ds, dh): N = R_x(dr) R_z(ds) N_bar, z the optical axis


def _module(unflipped: bool, trained_head: bool = True) -> RoadSfMModule:
    torch.manual_seed(0)
    ground = GroundNet(num_layers=18)
    if trained_head:  # an untrained head returns the prior for any image
        torch.nn.init.normal_(ground.head[-1].weight, std=0.5)
    return RoadSfMModule(DepthNet(num_layers=18), PoseNet(num_layers=18), ground, ground_unflipped=unflipped)


@pytest.fixture(scope="module")
def frames():
    torch.manual_seed(1)
    return torch.rand(2, 3, 3, 64, 160)


def _plain_and_flipped(model: RoadSfMModule, frames: torch.Tensor) -> tuple[dict, dict]:
    """The model's outputs on the frames, and on the frames with sample 1 mirrored (and flagged as flipped)."""
    mirrored = frames.clone()
    mirrored[1] = frames[1].flip(-1)
    with torch.no_grad():
        return model(frames), model(mirrored, torch.tensor([False, True]))


def test_a_flipped_sample_gets_the_mirror_of_the_unflipped_samples_plane(frames):
    plain, flipped = _plain_and_flipped(_module(unflipped=True).eval(), frames)
    assert torch.equal(flipped["normal"][0], plain["normal"][0])
    assert abs(float(plain["normal"][1, 0])) > 1e-3  # the test means something only if the roll is not zero
    assert flipped["normal"][1, 0].item() == pytest.approx(-plain["normal"][1, 0].item(), abs=1e-6)
    assert flipped["normal"][1, 1:].tolist() == pytest.approx(plain["normal"][1, 1:].tolist(), abs=1e-6)
    assert flipped["height"].tolist() == pytest.approx(plain["height"].tolist(), abs=1e-6)


def test_without_the_option_the_ground_cnn_sees_the_flipped_image(frames):
    plain, flipped = _plain_and_flipped(_module(unflipped=False).eval(), frames)
    # the network's own answer on the mirrored image, not the mirror of its answer on the original
    assert flipped["normal"][1, 0].item() != pytest.approx(-plain["normal"][1, 0].item(), abs=1e-4)


@pytest.mark.parametrize("unflipped, net_gradient", [(True, True), (False, False)])
def test_a_constant_mounting_roll_gets_a_net_gradient_only_when_unflipped(frames, unflipped, net_gradient):
    """A camera rolled by 0.87 deg (KITTI's mean mounting roll), one sample plain and one flipped, whose true
    plane's roll changes sign with the flip. From the prior (an untrained head), mirrored back both samples
    ask the roll bias for the same change; seen flipped their requests cancel and the bias gets none."""
    model = _module(unflipped=unflipped, trained_head=False).train()
    images = frames.clone()
    images[1] = frames[1].flip(-1)
    roll = torch.tensor(0.87).deg2rad()
    true_normal = torch.stack([torch.sin(roll), -torch.cos(roll), torch.tensor(0.0)])
    targets = torch.stack([true_normal, true_normal * torch.tensor([-1.0, 1.0, 1.0])])  # the flipped sample's plane
    out = model(images, torch.tensor([False, True]))
    loss = ((out["normal"] - targets) ** 2).sum()
    loss.backward()
    grad = model.ground_net.head[-1].bias.grad[ROLL].abs().item()
    if net_gradient:
        assert grad > 1e-3
    else:
        assert grad < 1e-6


def test_the_learned_mounting_starts_at_the_prior_and_rolls_every_frame_alike(frames):
    torch.manual_seed(0)
    ground = GroundNet(num_layers=18, learn_mounting=True).eval()
    with torch.no_grad():
        out = ground(frames[:, 0])
        assert out["normal"].tolist() == [[0.0, -1.0, 0.0]] * 2 and out["height"].tolist() == pytest.approx([1.65] * 2)
        ground.mounting.copy_(torch.tensor([0.0, 0.01, 0.02]))
        out = ground(frames[:, 0])
    # N = R_z(0.01) (0, -1, 0) = (sin 0.01, -cos 0.01, 0) for any image: the head is still zero
    expected = [math.sin(0.01), -math.cos(0.01), 0.0]
    for normal in out["normal"]:
        assert normal.tolist() == pytest.approx(expected, abs=1e-6)
    assert out["height"].tolist() == pytest.approx([1.67] * 2, abs=1e-6)
    assert "mounting" not in dict(GroundNet(num_layers=18).named_parameters())  # off: the paper's network


def test_an_adam_step_moves_the_mounting_by_the_learning_rate_in_radians(frames):
    """The head's bias moves a constant roll by lr * angle_scale a step (1e-4 * 0.005 rad = 3e-5 deg at the
    quickstart's units); the mounting, in radians, by lr: 0.0057 deg, 200x faster, towards the true roll."""
    model = RoadSfMModule(DepthNet(num_layers=18), PoseNet(num_layers=18),
                          GroundNet(num_layers=18, angle_scale=0.005, learn_mounting=True)).train()
    images = frames.clone()
    images[1] = frames[1].flip(-1)
    roll = torch.tensor(0.87).deg2rad()
    true_normal = torch.stack([torch.sin(roll), -torch.cos(roll), torch.tensor(0.0)])
    targets = torch.stack([true_normal, true_normal * torch.tensor([-1.0, 1.0, 1.0])])
    optimizer = torch.optim.Adam(model.ground_net.parameters(), lr=1e-4)
    out = model(images, torch.tensor([False, True]))
    ((out["normal"] - targets) ** 2).sum().backward()
    optimizer.step()
    with torch.no_grad():
        assert model.ground_net.mounting[ROLL].item() == pytest.approx(1e-4, rel=1e-3)  # the roll up, as the truth
        assert model.ground_net.head[-1].bias[ROLL].item() == pytest.approx(1e-4, rel=1e-3)  # one unit of 0.005 rad
