"""Specifications of roadsfm.models: the ResNet encoder, Depth-CNN, Pose-CNN and Ground-CNN."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
import torchvision

from roadsfm.geometry import invert_transform, pose_vec_to_transform
from roadsfm.models import DepthNet, GroundNet, PoseNet, ResnetEncoder, default_weights_path, disp_to_depth
from roadsfm.models.pose import local_correlation
from roadsfm.models.resnet import fold_batchnorm
from roadsfm.models.ground import ANGLE_RESIDUAL_SCALE, HEIGHT_RESIDUAL_SCALE, grid_pool

H, W = 64, 128


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture
def images():
    g = torch.Generator().manual_seed(0)
    return torch.rand(2, 3, H, W, generator=g), torch.rand(2, 3, H, W, generator=g)


@pytest.fixture
def hub_dir(tmp_path, monkeypatch):
    """A torch hub cache holding a randomly initialised torchvision ResNet-18 under the ImageNet file name."""
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path))
    torch.manual_seed(0)
    state = torchvision.models.resnet18(weights=None).state_dict()
    path = default_weights_path(18)
    path.parent.mkdir(parents=True)
    torch.save(state, path)
    return state


# --- encoder ------------------------------------------------------------------------------


def test_encoder_gives_five_levels_with_resnet18_channels_and_strides(images):
    features = ResnetEncoder()(images[0])
    assert [f.shape[1] for f in features] == [64, 64, 128, 256, 512]
    assert [(f.shape[2], f.shape[3]) for f in features] == [(H // 2**i, W // 2**i) for i in range(1, 6)]


def test_encoder_for_two_images_takes_six_channels(images):
    encoder = ResnetEncoder(num_input_images=2)
    assert encoder.conv1.in_channels == 6
    with pytest.raises(ValueError, match="images"):
        encoder(images[0])


def test_pretrained_encoder_loads_the_weights_from_the_torch_hub_cache(hub_dir):
    encoder = ResnetEncoder(pretrained=True)
    assert torch.equal(encoder.conv1.weight, hub_dir["conv1.weight"])
    assert torch.equal(encoder.layer4[1].conv2.weight, hub_dir["layer4.1.conv2.weight"])


def test_pretrained_pair_encoder_duplicates_and_halves_the_first_conv(hub_dir):
    weight = ResnetEncoder(pretrained=True, num_input_images=2).conv1.weight
    assert torch.equal(weight[:, :3], hub_dir["conv1.weight"] / 2) and torch.equal(weight[:, 3:], weight[:, :3])


def test_pretrained_pair_encoder_on_two_equal_images_responds_as_the_single_image_encoder(hub_dir, images):
    single, pair = ResnetEncoder(pretrained=True).eval(), ResnetEncoder(pretrained=True, num_input_images=2).eval()
    x = images[0]
    with torch.no_grad():
        assert torch.allclose(pair(torch.cat([x, x], 1))[-1], single(x)[-1], atol=1e-4)


def test_pretrained_encoder_reads_an_explicit_weights_file(tmp_path, monkeypatch):
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path / "empty"))
    state = torchvision.models.resnet18(weights=None).state_dict()
    torch.save(state, tmp_path / "weights.pth")
    encoder = ResnetEncoder(pretrained=True, weights_path=tmp_path / "weights.pth")
    assert torch.equal(encoder.bn1.running_var, state["bn1.running_var"])


def test_missing_pretrained_weights_raise_an_error_saying_where_to_put_them(tmp_path, monkeypatch):
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path))
    with pytest.raises(FileNotFoundError) as error:
        DepthNet(pretrained=True)
    message = str(error.value)
    assert str(tmp_path / "checkpoints" / "resnet18-f37072fd.pth") in message
    assert "IMAGENET1K_V1" in message and "pretrained=false" in message


def test_unsupported_depth_of_resnet_is_rejected():
    with pytest.raises(ValueError, match="num_layers"):
        ResnetEncoder(num_layers=20)


# --- Depth-CNN ----------------------------------------------------------------------------


def test_depth_net_gives_sigmoid_disparity_at_four_scales(images):
    disps = DepthNet()(images[0])
    assert [d.shape for d in disps] == [(2, 1, H // 2**s, W // 2**s) for s in range(4)]
    assert all(d.dtype == torch.float32 and 0 < d.min() and d.max() < 1 for d in disps)


def test_depth_net_rejects_a_size_not_divisible_by_32():
    with pytest.raises(ValueError, match="multiples of 32"):
        DepthNet()(torch.rand(1, 3, 60, 128))


def test_disp_to_depth_maps_zero_and_one_to_the_depth_range():
    depth = disp_to_depth(torch.tensor([0.0, 1.0]), 0.1, 100.0)
    assert torch.allclose(depth, torch.tensor([100.0, 0.1]))
    net = DepthNet(min_depth=0.5, max_depth=50.0)
    assert torch.allclose(net.disp_to_depth(torch.tensor([0.0, 1.0])), torch.tensor([50.0, 0.5]))


def test_depth_net_scales_subset_selects_the_heads(images):
    disps = DepthNet(scales=(0,))(images[0])
    assert len(disps) == 1 and disps[0].shape == (2, 1, H, W)


def test_depth_net_gives_the_same_disparity_in_channels_last(images):
    torch.manual_seed(0)
    net = DepthNet().eval()
    with torch.no_grad():
        reference = net(images[0])[0]
        net = net.to(memory_format=torch.channels_last)
        out = net(images[0].contiguous(memory_format=torch.channels_last))[0]
    assert torch.allclose(out, reference, atol=1e-5)


def test_depth_net_under_bf16_autocast_returns_float32_close_to_fp32(images):
    torch.manual_seed(0)
    net = DepthNet().eval()
    with torch.no_grad():
        reference = net(images[0])[0]
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = net(images[0])[0]
    assert out.dtype == torch.float32
    assert (out - reference).abs().max() < 0.02


def test_depth_net_backpropagates_into_the_encoder(images):
    net = DepthNet()
    sum(d.mean() for d in net(images[0])).backward()
    assert net.encoder.conv1.weight.grad.abs().sum() > 0


# --- Pose-CNN -----------------------------------------------------------------------------


def test_pose_net_gives_small_axis_angle_and_translation_at_initialisation(images):
    axis_angle, translation = PoseNet()(*images)
    assert axis_angle.shape == (2, 3) and translation.shape == (2, 3)
    # outputs are scaled by 0.01 (Monodepth2): an untrained net is near the identity motion
    assert axis_angle.abs().max() < 0.05 and translation.abs().max() < 0.05


def test_pose_net_feeds_pairs_in_temporal_order_and_inverts_for_a_future_source(images):
    torch.manual_seed(0)
    net = PoseNet().eval()
    target, source = images
    with torch.no_grad():
        past = net.transform(target, source, source_before_target=True)
        aa, tr = net(source, target)  # temporal order (I_s, I_t): the paper's T_{t->t-1} directly
        assert torch.allclose(past, pose_vec_to_transform(aa, tr), atol=1e-6)
        future = net.transform(target, source, source_before_target=False)
        aa, tr = net(target, source)  # temporal order (I_t, I_s): T_{s->t}, inverted (METHOD.md)
        assert torch.allclose(future, invert_transform(pose_vec_to_transform(aa, tr)), atol=1e-6)


def test_pose_net_gives_mutually_inverse_transforms_for_swapped_roles(images):
    torch.manual_seed(0)
    net = PoseNet().eval()
    a, b = images
    with torch.no_grad():
        b_T_a = net.transform(a, b, source_before_target=True)  # target a, source b before it
        a_T_b = net.transform(b, a, source_before_target=False)  # target b, source a after it
    assert torch.allclose(b_T_a @ a_T_b, torch.eye(4).expand(2, 4, 4), atol=1e-6)


def test_pose_net_batched_transforms_equal_one_transform_per_source(images):
    torch.manual_seed(0)
    net = PoseNet().eval()
    target, source = images
    sources = torch.stack([source, target.flip(-1)], dim=1)
    with torch.no_grad():
        batched = net.transforms(target, sources, source_before_target=[True, False])
        first = net.transform(target, sources[:, 0], source_before_target=True)
        second = net.transform(target, sources[:, 1], source_before_target=False)
    assert batched.shape == (2, 2, 4, 4)
    assert torch.allclose(batched[:, 0], first, atol=1e-6) and torch.allclose(batched[:, 1], second, atol=1e-6)


def test_pose_net_batched_transforms_need_one_flag_per_source(images):
    with pytest.raises(ValueError, match="source_before_target"):
        PoseNet().transforms(images[0], images[1][:, None], source_before_target=[True, False])


def test_pose_net_under_bf16_autocast_returns_a_float32_transform(images):
    with torch.autocast("cpu", dtype=torch.bfloat16):
        T = PoseNet().transform(*images, source_before_target=True)
    assert T.dtype == torch.float32 and T.shape == (2, 4, 4)


# --- Ground-CNN ---------------------------------------------------------------------------


def test_ground_net_starts_exactly_at_the_prior(images):
    out = GroundNet(normal_prior=(0.0, -1.0, 0.0), height_prior=1.7)(images[0])
    assert torch.equal(out["normal"], torch.tensor([[0.0, -1.0, 0.0]] * 2))
    assert torch.equal(out["height"], torch.tensor([1.7, 1.7]))
    assert torch.equal(out["residuals"], torch.zeros(2, 3))


def test_ground_net_head_learns_from_the_first_step(images):
    net = GroundNet()
    out = net(images[0])
    (out["height"].sum() + out["normal"][:, 2].sum()).backward()
    assert net.head[-1].weight.grad.abs().sum() > 0


def test_ground_net_unit_outputs_are_two_hundredths_of_a_radian_and_five_centimetres(images):
    net = GroundNet()
    with torch.no_grad():
        net.head[-1].bias.copy_(torch.tensor([1.0, 0.0, 1.0]))
    out = net(images[0])
    assert ANGLE_RESIDUAL_SCALE == 0.02 and HEIGHT_RESIDUAL_SCALE == 0.05
    assert torch.allclose(out["residuals"][0], torch.tensor([0.02, 0.0, 0.05]))
    assert torch.allclose(out["height"], torch.tensor([1.70, 1.70]))
    # pitch turns the normal within the y-z plane, keeping it a unit vector
    assert torch.allclose(out["normal"][0], torch.tensor([0.0, -torch.cos(torch.tensor(0.02)), -torch.sin(torch.tensor(0.02))]))


def test_ground_net_under_bf16_autocast_returns_float32_plane(images):
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = GroundNet()(images[0])
    assert all(v.dtype == torch.float32 for v in out.values())
    assert torch.equal(out["height"], torch.full((2,), 1.65))


def _encoder_statistics(net: GroundNet) -> list[torch.Tensor]:
    return [m.running_mean.clone() for m in net.encoder.modules() if isinstance(m, torch.nn.BatchNorm2d)]


def test_a_held_ground_net_at_its_zero_start_skips_its_encoder_and_returns_the_same_plane(images):
    torch.manual_seed(0)
    net = GroundNet(learn_mounting=True).train()
    with torch.no_grad():
        net.mounting.copy_(torch.tensor([0.01, -0.02, 0.03]))
    full = net(images[0])  # with gradient: the encoder runs (and its BatchNorm statistics move)
    before = _encoder_statistics(net)
    held = net(images[0], per_frame_gradient=False)
    for key in ("normal", "height", "residuals"):
        assert torch.equal(held[key], full[key]), key
    assert all(torch.equal(a, b) for a, b in zip(before, _encoder_statistics(net)))  # the encoder did not run
    held["normal"][:, 1].sum().backward()
    assert net.mounting.grad is not None and net.mounting.grad.abs().sum() > 0  # the mounting still trains
    # once the head has moved off zero, a held forward runs the encoder again
    with torch.no_grad():
        net.head[-1].bias[0] = 1e-3
        after_move = net(images[0], per_frame_gradient=False)
    assert not all(torch.equal(a, b) for a, b in zip(before, _encoder_statistics(net)))
    assert after_move["residuals"][:, 0].tolist() == pytest.approx([0.01 + 1e-3 * ANGLE_RESIDUAL_SCALE] * 2)
    # evaluation mode always runs the whole network (what the export traces)
    net.eval()
    with torch.no_grad():
        net.head[-1].bias.zero_()
        assert torch.equal(net(images[0])["normal"], full["normal"])


def test_ground_net_with_downsampled_input_gives_the_same_output_shapes(images):
    out = GroundNet(input_downsample=2)(images[0])
    assert out["normal"].shape == (2, 3) and out["height"].shape == (2,)


def test_ground_net_rejects_a_non_unit_normal_prior():
    with pytest.raises(ValueError, match="normal_prior"):
        GroundNet(normal_prior=(0.0, -2.0, 0.0))


def test_grid_pool_averages_each_cell_and_keeps_left_and_right_apart():
    # a 2 x 10 map: channel 0 is the column index, channel 1 the row index
    cols = torch.arange(10.0).expand(2, 10)
    features = torch.stack([cols, torch.tensor([[0.0], [1.0]]).expand(2, 10)])[None]  # (1, 2, 2, 10)
    assert torch.equal(grid_pool(features, (1, 1)), features.mean(dim=(2, 3)))
    # 10 columns in 4 cells: 3, 3, 2, 2 (tensor_split), cell-major: (channel 0, channel 1) of each cell in turn
    expected = torch.tensor([[1.0, 0.5, 4.0, 0.5, 6.5, 0.5, 8.5, 0.5]])
    assert torch.equal(grid_pool(features, (1, 4)), expected)
    # a mirrored map gives the cells in the opposite order: the head can tell left from right
    assert torch.equal(grid_pool(features, (1, 2)), torch.tensor([[2.0, 0.5, 7.0, 0.5]]))
    assert torch.equal(grid_pool(features.flip(-1), (1, 2)), torch.tensor([[7.0, 0.5, 2.0, 0.5]]))
    assert torch.equal(grid_pool(features, (2, 1)), torch.tensor([[4.5, 0.0, 4.5, 1.0]]))


def test_ground_net_with_a_pooling_grid_starts_at_the_prior_and_its_head_sees_every_cell(images):
    net = GroundNet(pool_grid=(1, 4))
    assert net.head[0].in_features == 4 * net.encoder.num_ch_enc[-1]
    out = net(images[0])
    assert torch.equal(out["normal"], torch.tensor([[0.0, -1.0, 0.0]] * 2))
    # every cell's block of the first layer gets a gradient once the last layer is off zero
    with torch.no_grad():
        net.head[-1].weight.normal_()
    net(images[0])["normal"][:, 0].sum().backward()
    grads = net.head[0].weight.grad.abs().view(256, 4, -1).sum(dim=(0, 2))
    assert bool((grads > 0).all())


@pytest.mark.parametrize("grid", [(0, 4), (1,), "14", (1.0, 4), (True, 2)])
def test_ground_net_rejects_a_bad_pooling_grid(grid):
    with pytest.raises(ValueError, match="pool_grid must be two positive integers"):
        GroundNet(pool_grid=grid)


@pytest.mark.parametrize("held", [False, True])
def test_ground_net_rejects_a_grid_finer_than_its_feature_map(images, held):
    # held: a warm-up forward at the zero start, which skips the encoder, refuses it as well
    net = GroundNet(pool_grid=(4, 4)).train()
    with pytest.raises(ValueError, match=r"pool_grid \(4, 4\) has more cells than the encoder's 2x4 feature map for a 64x128 input"):
        net(images[0], per_frame_gradient=not held)


@pytest.mark.parametrize("downsample", [1, 2, 3])
@pytest.mark.parametrize("size", [(64, 128), (96, 320), (33, 65), (31, 100), (192, 640)])
def test_ground_net_feature_size_is_the_encoders_output_size(size, downsample):
    net = GroundNet(input_downsample=downsample).eval()
    with torch.no_grad():
        features = net.features(torch.rand(1, 3, *size))
    assert net.feature_size(*size) == tuple(features.shape[2:])


def test_networks_accept_any_batch_size_smoke():
    x = torch.rand(3, 3, H, W)
    assert DepthNet()(x)[0].shape[0] == 3
    assert PoseNet().transform(x, x, True).shape == (3, 4, 4)
    assert GroundNet()(x[:1])["height"].shape == (1,)


def test_depth_net_init_depth_sets_the_starting_depth():
    torch.manual_seed(0)
    net = DepthNet(init_depth=10.0).eval()
    with torch.no_grad():
        depth = net.disp_to_depth(net(torch.rand(1, 3, 64, 128))[0])
    assert torch.allclose(depth.median(), torch.tensor(10.0), rtol=0.1)


def test_depth_net_rejects_init_depth_outside_its_range():
    with pytest.raises(ValueError, match="init_depth"):
        DepthNet(init_depth=200.0)


def test_pose_net_output_scale_multiplies_the_decoder_outputs(images):
    torch.manual_seed(0)
    small = PoseNet(output_scale=0.01).eval()
    large = PoseNet(output_scale=0.25).eval()
    large.load_state_dict(small.state_dict())
    with torch.no_grad():
        aa_s, tr_s = small(*images)
        aa_l, tr_l = large(*images)
    assert torch.allclose(tr_l, 25 * tr_s, rtol=1e-4, atol=1e-7) and torch.allclose(aa_l, 25 * aa_s, rtol=1e-4, atol=1e-7)


def test_pose_net_translation_scale_multiplies_only_the_translation(images):
    torch.manual_seed(0)
    plain = PoseNet(output_scale=0.01).eval()
    metric = PoseNet(output_scale=0.01, translation_scale=5.0).eval()
    metric.load_state_dict(plain.state_dict())
    with torch.no_grad():
        aa_p, tr_p = plain(*images)
        aa_m, tr_m = metric(*images)
    assert torch.allclose(aa_m, aa_p) and torch.allclose(tr_m, 500 * tr_p, rtol=1e-4, atol=1e-7)
    with pytest.raises(ValueError, match="translation_scale"):
        PoseNet(translation_scale=0.0)


def test_pose_net_with_a_downsampled_input_is_the_full_network_on_the_pooled_pair(images):
    torch.manual_seed(0)
    coarse = PoseNet(input_downsample=2).eval()
    full = PoseNet().eval()
    full.load_state_dict(coarse.state_dict())  # the same weights: the option adds none
    with torch.no_grad():
        aa_c, tr_c = coarse(*images)
        aa_f, tr_f = full(*(F.avg_pool2d(x, 2) for x in images))
        aa_same, _ = full(*images)
    assert torch.equal(aa_c, aa_f) and torch.equal(tr_c, tr_f)
    assert not torch.allclose(aa_c, aa_same)  # the pooling happened
    assert coarse.transform(images[0], images[1], True).shape == (images[0].shape[0], 4, 4)


@pytest.mark.parametrize("dy, dx", [(0, 0), (2, -1), (-3, 3), (1, 2)])
def test_local_correlation_peaks_at_the_offset_that_moves_a_onto_b(dy, dx):
    g = torch.Generator().manual_seed(3)
    a = torch.randn(2, 8, 12, 16, generator=g)
    b = torch.roll(a, shifts=(dy, dx), dims=(2, 3))  # b[y + dy, x + dx] = a[y, x]
    corr = local_correlation(a, b, 3)
    assert corr.shape == (2, 49, 12, 16)
    inner = corr[:, :, 3:-3, 3:-3]
    assert torch.equal(inner.argmax(dim=1), torch.full_like(inner[:, 0], (dy + 3) * 7 + (dx + 3), dtype=torch.long))
    assert torch.allclose(inner.amax(dim=1), torch.ones(()), atol=1e-5)  # a cosine: 1 where the features match
    assert corr.abs().max() <= 1 + 1e-5


def test_local_correlation_counts_positions_outside_b_as_zero():
    a, b = torch.ones(1, 2, 3, 3), torch.ones(1, 2, 3, 3)
    corr = local_correlation(a, b, 1)
    expected = torch.tensor([0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 1.0, 1.0])
    assert torch.allclose(corr[0, :, 0, 0], expected, atol=1e-6)


def test_local_correlation_refuses_a_bad_radius_or_unequal_shapes():
    x = torch.zeros(1, 2, 4, 4)
    for radius in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="radius must be a positive integer"):
            local_correlation(x, x, radius)
    with pytest.raises(ValueError, match="feature_a and feature_b"):
        local_correlation(x, torch.zeros(1, 2, 4, 5), 1)


def test_pose_net_with_correlation_starts_as_the_plain_pose_net(images):
    torch.manual_seed(0)
    plain = PoseNet().eval()
    torch.manual_seed(0)
    motion = PoseNet(correlation_radius=2).eval()
    missing, unexpected = motion.load_state_dict(plain.state_dict(), strict=False)
    assert not unexpected and missing and all(k.startswith(("motion.", "motion_in.")) for k in missing)
    with torch.no_grad():
        assert all(torch.equal(p, q) for p, q in zip(plain(*images), motion(*images)))  # the 1x1 conv starts at zero
        motion.motion_in.weight.normal_(std=0.1)
        moved = motion(*images)
        swapped = motion(images[1], images[0])
    assert not torch.allclose(moved[1], plain(*images)[1])  # once it is not zero, the correlation reaches the output
    assert not torch.allclose(moved[1], swapped[1])


def test_pose_net_with_correlation_trains_its_motion_branch_after_one_step(images):
    torch.manual_seed(0)
    net = PoseNet(correlation_radius=2, correlation_channels=4)
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
    for step in range(2):
        optimizer.zero_grad()
        _, translation = net(*images)
        translation.square().sum().backward()
        grad = net.motion.net[0].weight.grad
        if step == 0:  # the zero 1x1 conv passes no gradient back yet, but takes one itself
            assert net.motion_in.weight.grad.abs().sum() > 0 and (grad is None or grad.abs().sum() == 0)
        else:
            assert grad.abs().sum() > 0
        optimizer.step()


def test_pose_net_with_correlation_takes_sizes_the_strides_do_not_divide():
    net = PoseNet(correlation_radius=1).eval()
    x = torch.rand(1, 3, 37, 75)
    with torch.no_grad():
        assert net.transform(x, x.flip(-1), True).shape == (1, 4, 4)


@pytest.mark.parametrize("kwargs, message", [
    ({"correlation_radius": -1}, "correlation_radius must be a non-negative integer"),
    ({"correlation_radius": 1.5}, "correlation_radius must be a non-negative integer"),
    ({"correlation_radius": True}, "correlation_radius must be a non-negative integer"),
    ({"correlation_radius": 2, "correlation_channels": 0}, "correlation_channels must be a positive integer"),
])
def test_pose_net_refuses_a_bad_correlation_setting(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PoseNet(**kwargs)


@pytest.mark.parametrize("net", [PoseNet, GroundNet])
@pytest.mark.parametrize("factor", [0, -2, 1.5, True, "2"])
def test_pose_and_ground_nets_reject_a_bad_input_downsample(net, factor):
    with pytest.raises(ValueError, match="input_downsample must be a positive integer"):
        net(input_downsample=factor)


# --- inference copies with folded BatchNorms ----------------------------------------------------


def _randomise_batchnorm_statistics(net: torch.nn.Module) -> None:
    """Trained-looking BatchNorms: a fresh one's running statistics (0, 1) and affine (1, 0) fold to nearly nothing."""
    g = torch.Generator().manual_seed(1)
    for bn in (m for m in net.modules() if isinstance(m, torch.nn.BatchNorm2d)):
        c = bn.num_features
        bn.running_mean.copy_(0.3 * torch.randn(c, generator=g))
        bn.running_var.copy_(0.5 + torch.rand(c, generator=g))
        bn.weight.data.copy_(1.0 + 0.3 * torch.randn(c, generator=g))
        bn.bias.data.copy_(0.2 * torch.randn(c, generator=g))


@pytest.mark.parametrize("channels_last", [False, True])
def test_folded_networks_give_the_trained_networks_outputs_without_a_batchnorm(images, channels_last):
    torch.manual_seed(0)
    nets = {"depth": DepthNet(), "pose": PoseNet(), "ground": GroundNet()}
    for net in nets.values():
        _randomise_batchnorm_statistics(net)
        net.eval()
        if channels_last:
            net.to(memory_format=torch.channels_last)
    with torch.no_grad():
        for name, net in nets.items():
            keys = list(net.state_dict())
            folded = fold_batchnorm(net)
            assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules()), name
            assert list(net.state_dict()) == keys and any(isinstance(m, torch.nn.BatchNorm2d) for m in net.modules())
            encoder_input = torch.cat(images, 1) if name == "pose" else images[0]
            pairs = list(zip(net.encoder(encoder_input), folded.encoder(encoder_input)))  # every feature level
            if name == "pose":
                pairs += list(zip(net(*images), folded(*images)))  # axis-angle and translation
            elif name == "depth":
                pairs += list(zip(net(images[0]), folded(images[0])))  # the disparities at each scale
            for reference, out in pairs:
                scale = reference.abs().max().clamp_min(1e-6)
                assert ((out - reference).abs().max() / scale) < 1e-4, name


def test_folded_pose_net_with_correlation_gives_the_trained_outputs(images):
    torch.manual_seed(0)
    net = PoseNet(correlation_radius=2)
    _randomise_batchnorm_statistics(net)
    net.eval()
    with torch.no_grad():
        net.motion_in.weight.normal_(std=0.1)
        folded = fold_batchnorm(net)
        assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
        for reference, out in zip(net(*images), folded(*images)):
            assert ((out - reference).abs().max() / reference.abs().max()) < 1e-4
