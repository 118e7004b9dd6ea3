"""Validation metrics logged during training: the ground-normal error and its signed pitch / roll offsets."""

from __future__ import annotations

import math

import pytest
import torch

from roadsfm.metrics import TrainingValidationMetrics


def tilted(pitch_deg: float, roll_deg: float = 0.0) -> torch.Tensor:
    p, r = math.radians(pitch_deg), math.radians(roll_deg)
    n = torch.tensor([math.sin(r), -math.cos(p) * math.cos(r), math.sin(p) * math.cos(r)], dtype=torch.float64)
    return n / n.norm()


def test_normal_error_and_signed_offsets_of_a_plane_tilted_from_the_truth():
    gt = torch.stack([tilted(0.3), tilted(-0.6, 0.2), tilted(0.0)])
    pred = torch.stack([tilted(0.8), tilted(-0.1, 0.2), tilted(0.5)])  # every frame 0.5 deg too far forward
    batch = {"has_plane_gt": torch.tensor([True, True, False]), "plane_gt": torch.cat([gt, torch.full((3, 1), 1.65)], 1)}
    metric = TrainingValidationMetrics()
    metric.update(batch, {"normal": pred.float(), "height": torch.full((3,), 1.65)}, frame_ids=[0, -1], camera_height=1.65)
    result = metric.compute()
    assert result["ground/normal_err_deg"] == pytest.approx(0.5, abs=1e-3)  # frame 2 has no GT: left out
    assert result["ground/pitch_bias_deg"] == pytest.approx(0.5, abs=1e-3)
    assert result["ground/roll_bias_deg"] == pytest.approx(0.0, abs=1e-3)
    assert "pose/t_err_m" not in result and "depth/median/abs_rel" not in result
