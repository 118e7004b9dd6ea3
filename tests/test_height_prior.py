"""E_a, the height prior (losses.scale.height_prior_loss): the batch's mean h_t against the calibrated h_c."""

from __future__ import annotations

import pytest
import torch
from train_helpers import compose_config, tiny_overrides

from roadsfm.bench import make_batch
from roadsfm.losses import height_prior_loss
from roadsfm.training import build_model


def test_the_prior_is_the_squared_offset_of_the_batch_mean_in_sds():
    assert float(height_prior_loss(torch.tensor([1.65, 1.65]), 1.65, 0.05)) == 0.0
    # a per-frame heave about h_c costs nothing: only the mean is held
    assert float(height_prior_loss(torch.tensor([1.55, 1.75]), 1.65, 0.05)) == pytest.approx(0.0, abs=1e-9)
    assert float(height_prior_loss(torch.tensor([1.34, 1.34]), 1.65, 0.05)) == pytest.approx((0.31 / 0.05) ** 2, rel=1e-5)


def test_its_gradient_pulls_every_frame_alike_towards_h_c():
    height = torch.tensor([1.30, 1.40, 1.50, 1.60], requires_grad=True)
    height_prior_loss(height, 1.65, 0.05).backward()
    # d/dh_i ((mean - h_c) / sd)^2 = 2 (mean - h_c) / (sd^2 B): the same for each frame, negative below h_c
    expected = 2 * (1.45 - 1.65) / (0.05**2 * 4)
    assert torch.allclose(height.grad, torch.full((4,), expected), rtol=1e-5)


@pytest.mark.parametrize(("kwargs", "match"), [(dict(height=torch.ones(2, 1)), "height must have shape"),
                                               (dict(height=torch.ones(0)), "height must have shape"),
                                               (dict(sd_m=0.0), "sd_m must be > 0")])
def test_bad_arguments_are_named(kwargs, match):
    args = dict(height=torch.ones(2), camera_height=1.65, sd_m=0.05) | kwargs
    with pytest.raises(ValueError, match=match):
        height_prior_loss(**args)


def test_module_adds_the_weighted_prior_and_the_config_checks_it(tiny_world, tmp_path):
    cfg = compose_config("train", tiny_overrides(tiny_world) + ["loss.height_prior=0.5"], tmp_path)
    model = build_model(cfg)
    batch = make_batch(2, 64, 160)
    with torch.no_grad():
        out = model(batch["image"])
        terms = model.compute_losses(batch, out)
        out["height"] = out["height"] - 0.1  # the gauge walked 10 cm down
        walked = model.compute_losses(batch, out)
    assert float(terms["height_prior"]) == pytest.approx(0.0, abs=1e-6)  # an untrained Ground-CNN sits at h_c
    assert float(walked["height_prior"]) == pytest.approx(4.0, rel=1e-3)  # (0.1 / 0.05)^2
    s = model.loss_settings
    base = s.mu * walked["photometric"] + s.smoothness * walked["smoothness"] + s.xi * walked["homography"]
    base = base + s.road_depth * walked["road_depth"] + s.vertical * walked.get("vertical", 0.0)
    assert float(walked["total"]) == pytest.approx(float(base + 0.5 * walked["height_prior"]), rel=1e-5)
    default = build_model(compose_config("train", tiny_overrides(tiny_world), tmp_path / "default"))
    with torch.no_grad():
        assert "height_prior" not in default.compute_losses(batch, default(batch["image"]))  # off by default
    for override, match in (("loss.height_prior=-1", r"loss\.height_prior must be"),
                            ("loss.height_prior_sd_m=0", r"loss\.height_prior_sd_m must be > 0")):
        with pytest.raises(Exception, match=match):
            build_model(compose_config("train", tiny_overrides(tiny_world) + [override], tmp_path / "bad"))
    ablation = compose_config("train", tiny_overrides(tiny_world) + ["experiment=monodepth2", "loss.height_prior=0.1"],
                              tmp_path / "md2")
    with pytest.raises(Exception, match=r"loss\.height_prior=0"):
        build_model(ablation)
