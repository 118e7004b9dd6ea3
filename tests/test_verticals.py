"""Specifications of the up direction from vertical structures (geometry.verticals) and of E_v (losses.vertical)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

from roadsfm.bench import make_batch
from roadsfm.evaluation.ground import normal_angle_deg, normal_tilts_deg
from roadsfm.geometry.verticals import vertical_normal
from roadsfm.losses import vertical_loss
from roadsfm.training import build_model
from train_helpers import compose_config, tiny_overrides

H, W = 192, 640
K = np.array([[371.2, 0.0, 319.5], [0.0, 368.64, 95.5], [0.0, 0.0, 1.0]])  # the synthetic world's camera


def _up(pitch_deg: float, roll_deg: float) -> np.ndarray:
    """The up direction of a camera pitched and rolled against the world (the convention of normal_tilts_deg)."""
    n = np.array([math.tan(math.radians(roll_deg)), -1.0, math.tan(math.radians(pitch_deg))])
    return n / np.linalg.norm(n)


def _posts(up: np.ndarray, seed: int = 0, count: int = 14) -> np.ndarray:
    """An image of `count` vertical posts (4-9 m away, 0.3 m wide, 6 m tall) in a camera whose up direction is `up`."""
    rng = np.random.default_rng(seed)
    # a world frame: y down along -up, x right orthogonal to it, z forward
    y = -up
    x = np.cross(y, [0.0, 0.0, 1.0])
    x = -x / np.linalg.norm(x) if x[0] < 0 else x / np.linalg.norm(x)
    z = np.cross(x, y)
    img = np.full((H, W), 60, np.uint8)
    for _ in range(count):
        lateral, depth = rng.uniform(-6.0, 6.0), rng.uniform(4.0, 9.0)
        corners = []
        for dx, dh in ((0.0, 1.6), (0.3, 1.6), (0.3, -4.4), (0.0, -4.4)):  # from 1.6 m below to 4.4 m above the camera
            p = (lateral + dx) * x + dh * y + depth * z
            q = K @ p
            corners.append(q[:2] / q[2])
        # drawn with 1/16-pixel vertex precision and anti-aliasing
        pts = np.round(np.array(corners) * 16).astype(np.int32)
        cv2.fillPoly(img, [pts], int(rng.integers(150, 250)), lineType=cv2.LINE_AA, shift=4)
    return img


@pytest.mark.parametrize(("pitch", "roll"), [(0.0, 0.0), (1.0, 0.87), (-1.5, -2.0), (0.5, 3.0)])
def test_posts_give_the_cameras_up_direction(pitch, roll):
    truth = _up(pitch, roll)
    est = vertical_normal(_posts(truth), K)
    assert est.valid and est.segments >= 8
    assert est.normal[1] < 0 and np.linalg.norm(est.normal) == pytest.approx(1.0)
    p, r = normal_tilts_deg(est.normal[None])
    assert r[0] == pytest.approx(roll, abs=0.1)
    assert p[0] == pytest.approx(pitch, abs=0.3)  # the pitch is read from the posts' convergence: less certain


def test_a_mirrored_image_gives_the_mirrored_direction():
    truth = _up(0.8, 1.5)
    img = _posts(truth, seed=3)
    mirrored_K = K.copy()
    mirrored_K[0, 2] = W - 1 - K[0, 2]
    a = vertical_normal(img, K).normal
    b = vertical_normal(np.ascontiguousarray(img[:, ::-1]), mirrored_K).normal
    assert b == pytest.approx(a * np.array([-1.0, 1.0, 1.0]), abs=2e-3)


def test_excluded_pixels_give_no_segments():
    img = _posts(_up(0.0, 1.0))
    est = vertical_normal(img, K, exclude=np.ones((H, W), bool))
    assert est.segments == 0 and not est.valid
    assert est.normal == pytest.approx([0.0, -1.0, 0.0])  # invalid estimates fall back to the level camera


def test_an_image_without_structure_is_not_a_label():
    est = vertical_normal(np.full((H, W), 128, np.uint8), K)
    assert not est.valid


@pytest.mark.parametrize(("args", "name"), [
    ({"gray": np.zeros((H, W), np.float32), "K": K}, "gray"),
    ({"gray": np.zeros((H, W, 3), np.uint8), "K": K}, "gray"),
    ({"gray": np.zeros((H, W), np.uint8), "K": np.eye(4)}, "K"),
    ({"gray": np.zeros((H, W), np.uint8), "K": K, "exclude": np.zeros((10, 10), bool)}, "exclude"),
])
def test_bad_inputs_are_named(args, name):
    with pytest.raises(ValueError, match=name):
        vertical_normal(**args)


def test_rendered_world_frames_give_their_planes_to_a_few_tenths_of_a_degree(tmp_path):
    # the synthetic world's own renderer at its 640x192, against the exact GT planes (mounting roll +0.87 deg)
    from roadsfm.data.synthetic.config import preset
    from roadsfm.data.synthetic.world import SequenceWorld

    cfg = preset("default").replace(train_frames=(60,), val_frames=(), test_frames=(), seed=777)
    world = SequenceWorld(cfg, 0, 60)
    est, gt = [], []
    for f in range(0, 60, 10):
        frame = world.render(f)
        gray = cv2.cvtColor(frame.image, cv2.COLOR_RGB2GRAY)
        e = vertical_normal(gray, world.K, frame.road)
        assert e.valid
        est.append(e.normal)
        gt.append(world.trajectory.normal[f])
    err = normal_angle_deg(np.array(est), np.array(gt))
    prior = normal_angle_deg(np.tile([0.0, -1.0, 0.0], (len(gt), 1)), np.array(gt))
    assert err.mean() < 0.5 and err.mean() < 0.5 * prior.mean()


def test_vertical_loss_is_the_l1_of_the_tilt_components():
    normal = torch.tensor([[0.01, -1.0, 0.02], [0.0, -1.0, 0.0]])
    label = torch.tensor([[0.0, -1.0, 0.0], [0.03, -1.0, -0.01]])
    assert float(vertical_loss(normal, label)) == pytest.approx((0.03 + 0.04) / 2)
    assert float(vertical_loss(normal, label, torch.tensor([True, False]))) == pytest.approx(0.03)
    none = vertical_loss(normal.requires_grad_(), label, torch.tensor([False, False]))
    assert float(none) == 0.0 and none.requires_grad


@pytest.mark.parametrize(("kwargs", "name"), [
    ({"normal": torch.zeros(2, 4), "label": torch.zeros(2, 4)}, "normal"),
    ({"normal": torch.zeros(2, 3), "label": torch.zeros(3, 3)}, "label"),
    ({"normal": torch.zeros(2, 3), "label": torch.zeros(2, 3), "valid": torch.ones(3, dtype=torch.bool)}, "valid"),
])
def test_vertical_loss_names_bad_shapes(kwargs, name):
    with pytest.raises(ValueError, match=name):
        vertical_loss(**kwargs)


def test_paper_config_has_no_vertical_term_and_reads_no_labels(tmp_path):
    paper = compose_config("train", ["loss=paper"], tmp_path / "paper")
    default = compose_config("train", [], tmp_path / "default")
    assert paper.loss.vertical == 0.0 and paper.data.vertical_labels is False
    assert default.loss.vertical == 1.0 and default.data.vertical_labels is True


def _warm_model(tiny_world, tmp_path, extra):
    cfg = compose_config("train", tiny_overrides(tiny_world) + ["model.ground_warmup_steps=100", *extra], tmp_path)
    model = build_model(cfg)
    model.train()
    return model


def test_in_the_warmup_e_v_trains_the_mounting_alone(tiny_world, tmp_path):
    model = _warm_model(tiny_world, tmp_path, ["model.ground_net.learn_mounting=true"])
    batch = make_batch(2, 64, 160)
    batch["road_mask"][:, :, 40:] = 1.0
    batch["vertical_normal"] = torch.tensor([[0.02, -1.0, 0.01]] * 2)
    batch["vertical_valid"] = torch.tensor([True, True])
    out = model(batch["image"])
    assert not out["normal"].requires_grad and not out["height"].requires_grad
    terms = model.compute_losses(batch, out)
    (terms["total"] - model.loss_settings.vertical * terms["vertical"]).backward(retain_graph=True)
    assert all(p.grad is None or not p.grad.any() for p in model.ground_net.parameters())  # the rest: no gradient
    model.zero_grad()
    terms["vertical"].backward()
    mounting = model.ground_net.mounting
    assert mounting.grad is not None and mounting.grad[:2].abs().min() > 0  # pitch and roll pulled towards the label
    others = [p for p in model.ground_net.parameters() if p is not mounting]
    assert all(p.grad is None or not p.grad.any() for p in others)  # the per-frame residuals are held


@pytest.mark.parametrize("extra", [["model.ground_net.learn_mounting=true"], ["loss.vertical=0"]])
def test_skipping_the_held_encoder_changes_no_loss_and_no_gradient(tiny_world, tmp_path, extra, monkeypatch):
    """In the warm-up the Ground-CNN's zero head makes its encoder's output irrelevant; not running it (GroundNet's
    skip) gives the same losses and gradients, to the bit, as running it."""
    from roadsfm.models import GroundNet

    batch = make_batch(2, 64, 160)
    batch["road_mask"][:, :, 40:] = 1.0
    batch["vertical_normal"] = torch.tensor([[0.02, -1.0, 0.01]] * 2)
    batch["vertical_valid"] = torch.tensor([True, True])
    results = []
    for skip in (True, False):
        torch.manual_seed(0)
        model = _warm_model(tiny_world, tmp_path / str(skip), extra)
        if not skip:
            monkeypatch.setattr(GroundNet, "_head_is_zero", lambda self: False)
        terms = model.compute_losses(batch, model(batch["image"]))
        terms["total"].backward()
        grads = {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
        results.append(({k: v.detach() for k, v in terms.items()}, grads))
        monkeypatch.undo()
    (terms_skip, grads_skip), (terms_full, grads_full) = results
    assert terms_skip.keys() == terms_full.keys()
    assert all(torch.equal(terms_skip[k], terms_full[k]) for k in terms_full)
    assert grads_skip.keys() == grads_full.keys() and len(grads_full) > 0
    assert all(torch.equal(grads_skip[n], grads_full[n]) for n in grads_full)


@pytest.mark.parametrize("extra", [["loss.vertical=0", "model.ground_net.learn_mounting=true"], []])
def test_without_e_v_or_a_mounting_the_warmup_holds_the_ground_cnn(tiny_world, tmp_path, extra):
    model = _warm_model(tiny_world, tmp_path, extra)
    out = model(make_batch(2, 64, 160)["image"])
    assert not out["normal_vertical"].requires_grad


def test_after_the_warmup_e_v_trains_the_per_frame_residuals(tiny_world, tmp_path):
    cfg = compose_config("train", tiny_overrides(tiny_world) + ["model.ground_warmup_steps=0"], tmp_path)
    model = build_model(cfg)
    model.train()
    batch = make_batch(2, 64, 160)
    batch["vertical_normal"] = torch.tensor([[0.02, -1.0, 0.01]] * 2)
    out = model(batch["image"])
    model.compute_losses(batch, out)["vertical"].backward()
    assert model.ground_net.head[-1].weight.grad.abs().sum() > 0


def test_a_batch_without_labels_is_a_named_error(tiny_world, tmp_path):
    model = _warm_model(tiny_world, tmp_path, [])
    batch = make_batch(2, 64, 160)
    del batch["vertical_normal"], batch["vertical_valid"]
    with torch.no_grad():
        out = model(batch["image"])
    with pytest.raises(ValueError, match="data.vertical_labels"):
        model.compute_losses(batch, out)


def test_dataset_labels_follow_the_flip_and_come_from_the_native_frame(tiny_world):
    from roadsfm.data.datamodule import SyntheticDataModule

    dm = SyntheticDataModule(root=tiny_world, height=64, width=160, batch_size=2, num_workers=0, vertical_labels=True,
                             generate=False, test_frame_ids=[0])
    ds = dm.dataset("train")
    seen = {}
    for epoch in range(12):
        s = ds[(0, epoch)]
        seen.setdefault(bool(s["flipped"]), s)
    assert set(seen) == {False, True}  # both draws occur within a few epochs
    plain, flipped = seen[False]["vertical_normal"], seen[True]["vertical_normal"]
    assert flipped.tolist() == pytest.approx((plain * torch.tensor([-1.0, 1.0, 1.0])).tolist())
    assert bool(seen[False]["vertical_valid"]) == bool(seen[True]["vertical_valid"])
    assert "vertical_normal" not in dm.dataset("test")[0]  # evaluation reads no labels
