"""Per-network learning rates (roadsfm.optimization, conf/optim's lr_scale)."""

from __future__ import annotations

import pytest
import torch
from torch import nn
from train_helpers import compose_config, tiny_overrides

from roadsfm.optimization import apply_lr_scale, check_lr_scale, parameter_groups
from roadsfm.training import build_model, train


class Two(nn.Module):
    def __init__(self):
        super().__init__()
        self.pose_net = nn.Sequential(nn.Linear(2, 2), nn.Linear(2, 1))
        self.depth_net = nn.Linear(2, 1)


def adam(module, lr_scale, lr=1e-3):
    return apply_lr_scale(torch.optim.Adam(parameter_groups(module, check_lr_scale(lr_scale)), lr=lr))


def test_each_parameter_takes_the_factor_of_its_longest_prefix():
    module = Two()
    optimizer = adam(module, {"pose_net": 3, "pose_net.1": 0.5})
    lr_of = {id(p): g["lr"] for g in optimizer.param_groups for p in g["params"]}
    named = dict(module.named_parameters())
    assert lr_of[id(named["pose_net.0.weight"])] == pytest.approx(3e-3)
    assert lr_of[id(named["pose_net.1.bias"])] == pytest.approx(5e-4)
    assert lr_of[id(named["depth_net.weight"])] == pytest.approx(1e-3)
    assert sum(len(g["params"]) for g in optimizer.param_groups) == len(named)  # each parameter once


def test_adam_steps_scale_with_the_factor():
    # Adam's first step moves every weight by lr (sign of its gradient): 3x lr is a 3x step
    module = Two()
    before = {k: v.detach().clone() for k, v in module.named_parameters()}
    optimizer = adam(module, {"pose_net": 3})
    x = torch.randn(4, 2)
    (module.pose_net(x).sum() + module.depth_net(x).sum()).backward()
    optimizer.step()
    moved = {k: (v.detach() - before[k]).abs().max().item() for k, v in module.named_parameters()}
    assert moved["pose_net.1.bias"] == pytest.approx(3e-3, rel=1e-3)
    assert moved["depth_net.bias"] == pytest.approx(1e-3, rel=1e-3)


@pytest.mark.parametrize("lr_scale", [None, {}, {"pose_net": 1, "depth_net": 1.0, "ground_net": 1}])
def test_no_factors_or_factors_of_one_are_the_plain_single_group(lr_scale):
    module = Two()  # it has no ground_net: a factor of 1 names nothing and is not refused
    optimizer = adam(module, lr_scale)
    assert len(optimizer.param_groups) == 1 and "lr_scale" not in optimizer.param_groups[0]


@pytest.mark.parametrize("lr_scale, message", [
    ({"pose_net": 0}, "optim.lr_scale.pose_net must be a number > 0"),
    ({"pose_net": "fast"}, "optim.lr_scale.pose_net must be a number > 0"),
    ({"pose_net": float("nan")}, "optim.lr_scale.pose_net must be a number > 0"),
    ({"pose_net.": 2}, "is not a module name"),
    ([("pose_net", 2)], "must map module names to factors"),
])
def test_bad_factors_are_refused(lr_scale, message):
    with pytest.raises(ValueError, match=message):
        check_lr_scale(lr_scale)


def test_a_key_that_matches_no_parameter_is_refused_with_the_networks_named():
    with pytest.raises(ValueError, match=r"no parameters under pose_nett \(the networks are depth_net, pose_net\)"):
        parameter_groups(Two(), {"pose_nett": 2.0})


def test_the_override_reaches_the_trainers_optimizer_and_survives_a_resume(tiny_world, tmp_path):
    overrides = tiny_overrides(tiny_world) + ["+trainer.max_steps=2", "optim.lr_scale.pose_net=3"]
    train(compose_config("train", overrides, tmp_path / "a"))
    last = tmp_path / "a" / "checkpoints" / "last.ckpt"
    groups = torch.load(last, weights_only=False)["optimizer_states"][0]["param_groups"]
    assert sorted((g["name"], g["lr"]) for g in groups) == [("pose_net", pytest.approx(3e-4)), ("rest", pytest.approx(1e-4))]
    resumed = compose_config("train", overrides[:-2] + ["trainer.max_epochs=2", "optim.lr_scale.pose_net=3",
                                                        f"ckpt_path={last}"], tmp_path / "b")
    train(resumed)
    groups = torch.load(tmp_path / "b" / "checkpoints" / "last.ckpt", weights_only=False)["optimizer_states"][0]["param_groups"]
    assert sorted(g["lr"] for g in groups) == [pytest.approx(1e-4), pytest.approx(3e-4)]  # not scaled twice


# "1": one group against the checkpoint's two (torch would fail on the count); "2": two groups against two
# (torch would go on with the checkpoint's 3x)
@pytest.mark.parametrize("factor", ["1", "2"])
def test_resuming_with_other_factors_is_refused_with_the_checkpoint_named(tiny_world, tmp_path, factor):
    overrides = tiny_overrides(tiny_world) + ["+trainer.max_steps=1", "optim.lr_scale.pose_net=3"]
    train(compose_config("train", overrides, tmp_path / "a"))
    last = tmp_path / "a" / "checkpoints" / "last.ckpt"
    resumed = overrides[:-2] + ["+trainer.max_steps=2", f"optim.lr_scale.pose_net={factor}", f"ckpt_path={last}"]
    with pytest.raises(ValueError, match=r"last\.ckpt was trained with the lr factors \[1\.0, 3\.0\] \(optim\.lr_scale\)"):
        train(compose_config("train", resumed, tmp_path / "b"))


def test_the_default_config_trains_everything_at_one_lr(tmp_path):
    cfg = compose_config("train", ["experiment=quickstart"], tmp_path)
    assert dict(cfg.optim.lr_scale) == {"depth_net": 1.0, "pose_net": 1.0, "ground_net": 1.0}
    optimizer = build_model(cfg).configure_optimizers()["optimizer"]
    assert len(optimizer.param_groups) == 1 and optimizer.param_groups[0]["lr"] == 1e-4
