"""The tilt readout of the Ground-CNN's features (evaluation/readout.py) and `diagnose readout`."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from roadsfm.evaluation import readout
from roadsfm.evaluation.diagnose import main


def test_a_linear_target_is_read_out_on_new_rows():
    rng = np.random.default_rng(0)
    w = rng.normal(size=(30, 2))
    x_fit, x_test = rng.normal(size=(80, 30)), rng.normal(size=(40, 30))
    y_fit = x_fit @ w + 0.1 * rng.normal(size=(80, 2))
    y_test = x_test @ w
    result = readout.ridge_readout(x_fit, y_fit, x_test, y_test)
    for col in result["columns"]:
        assert col["test_corr"] > 0.99 and col["fit_loo_corr"] > 0.99
        assert col["test_rmse"] < 0.1 * col["test_truth_std"]
    assert result["fit_rows"] == 80 and result["test_rows"] == 40 and result["features"] == 30


def test_the_kernel_form_and_its_leave_one_out_match_a_plain_ridge_fit_row_by_row():
    rng = np.random.default_rng(4)
    x_fit, x_test = rng.normal(size=(12, 40)) * 3 + 1, rng.normal(size=(6, 40))
    y_fit, y_test = rng.normal(size=12), rng.normal(size=6)
    col = readout.ridge_readout(x_fit, y_fit, x_test, y_test, ridge=[0.5])["columns"][0]
    mean, std = x_fit.mean(0), x_fit.std(0)
    a, b = (x_fit - mean) / std, (x_test - mean) / std
    yc = y_fit - y_fit.mean()
    lam = 0.5 * 12

    def ridge(rows):
        return np.linalg.solve(a[rows].T @ a[rows] + lam * np.eye(40), a[rows].T @ yc[rows])

    pred = b @ ridge(np.arange(12)) + y_fit.mean()
    assert col["test_rmse"] == pytest.approx(np.sqrt(np.mean((pred - y_test) ** 2)), rel=1e-6)
    loo = np.array([a[i] @ ridge(np.delete(np.arange(12), i)) for i in range(12)])
    assert col["fit_loo_corr"] == pytest.approx(np.corrcoef(loo, yc)[0, 1], abs=1e-4)


def test_a_target_the_features_do_not_hold_is_not_read_out():
    rng = np.random.default_rng(1)
    x_fit, x_test = rng.normal(size=(80, 50)), rng.normal(size=(200, 50))
    col = readout.ridge_readout(x_fit, rng.normal(size=80), x_test, rng.normal(size=200))["columns"][0]
    assert abs(col["test_corr"]) < 0.3
    assert col["test_rmse"] > 0.95 * col["test_truth_std"]  # no better than the fit mean
    assert col["ridge"] >= 1.0  # leave-one-out picks strong shrinkage


class FeatureMaps:
    """A stand-in Ground-CNN whose deepest features are built from each image's (pitch, roll) label:
    the pitch raises every cell, the roll raises the left half and lowers the right half by the same amount,
    so the global average does not move with it."""

    def __init__(self, channels: int = 6, h: int = 2, w: int = 8) -> None:
        g = torch.Generator().manual_seed(0)
        self.base = torch.randn(channels, h, w, generator=g)
        self.pitch_dir, self.roll_dir = torch.randn(channels, 1, 1, generator=g), torch.randn(channels, 1, 1, generator=g)
        self.side = torch.ones(1, 1, w)
        self.side[..., w // 2:] = -1.0

    def features(self, labels: torch.Tensor) -> torch.Tensor:
        pitch, roll = labels[:, 0, 0, 0].view(-1, 1, 1, 1), labels[:, 1, 0, 0].view(-1, 1, 1, 1)
        return self.base + pitch * self.pitch_dir + roll * self.roll_dir * self.side


def _labelled_set(net: FeatureMaps, n: int, seed: int):
    rng = np.random.default_rng(seed)
    tilts = rng.normal(scale=[0.7, 0.6], size=(n, 2))
    images = torch.zeros(n, 3, 4, 4)  # the stand-in reads its labels from the first two channels
    images[:, 0], images[:, 1] = torch.as_tensor(tilts[:, :1, None], dtype=torch.float32), torch.as_tensor(
        tilts[:, 1:, None], dtype=torch.float32)
    return readout.pooled_features(net, images.split(16), [(1, 1), (1, 4)]), tilts


def test_global_pooling_hides_a_left_right_tilt_that_cells_side_by_side_keep():
    net = FeatureMaps()
    result = readout.tilt_readout(_labelled_set(net, 60, 2), {"new roads": _labelled_set(net, 50, 3)})
    one, four = result["1x1"]["new roads"], result["1x4"]["new roads"]
    assert one["pitch"]["test_corr"] > 0.99 and four["pitch"]["test_corr"] > 0.99
    assert four["roll"]["test_corr"] > 0.99
    assert one["roll"]["test_corr"] is None or abs(one["roll"]["test_corr"]) < 0.3
    assert one["roll"]["test_rmse"] > 0.9 * one["roll"]["test_truth_std"]
    table = readout.format_readout(result)
    assert "| 1x4 | new roads |" in table and "| 1x1 | new roads |" in table


def test_pooled_features_have_one_block_of_channels_per_cell_and_refuse_too_fine_a_grid():
    net = FeatureMaps(channels=6, h=2, w=8)
    images = torch.zeros(5, 3, 4, 4)
    pooled = readout.pooled_features(net, [images], [(1, 1), (2, 4)])
    assert pooled[(1, 1)].shape == (5, 6) and pooled[(2, 4)].shape == (5, 48)
    with pytest.raises(ValueError, match="3x1 has more cells than the 2x8 feature map"):
        readout.pooled_features(net, [images], [(3, 1)])


def test_grids_and_bad_inputs_are_named():
    assert readout.parse_grid("1x4") == (1, 4) and readout.parse_grid("2X3") == (2, 3)
    for bad in ("4", "1x0", "axb", "1x2x3"):
        with pytest.raises(ValueError, match="grid"):
            readout.parse_grid(bad)
    x = np.zeros((5, 3))
    with pytest.raises(ValueError, match="differ in width"):
        readout.ridge_readout(x, np.zeros(5), np.zeros((4, 2)), np.zeros(4))
    with pytest.raises(ValueError, match="at least 3 fit"):
        readout.ridge_readout(x[:2], np.zeros(2), x, np.zeros(5))
    with pytest.raises(ValueError, match="ridge weights must be positive"):
        readout.ridge_readout(x, np.zeros(5), x, np.zeros(5), ridge=[0.0])


def test_readout_command_reads_a_checkpoints_ground_cnn_on_a_world(tiny_world, trained_checkpoint, tmp_path, capsys):
    out = tmp_path / "readout.json"
    main(["readout", str(trained_checkpoint), "--fit", str(tiny_world), "--test", str(tiny_world),
          "--grids", "1x1", "1x4", "--out", str(out)])
    saved = json.loads(out.read_text())
    assert set(saved) == {"1x1", "1x4"}
    cell = saved["1x4"][str(tiny_world)]
    assert cell["pitch"]["fit_rows"] == cell["pitch"]["test_rows"] > 2
    assert cell["pitch"]["test_truth_std"] > 0 and cell["roll"]["test_truth_std"] > 0  # the tiny world's road tilts
    printed = capsys.readouterr().out
    assert f"| 1x4 | {tiny_world} |" in printed


def test_readout_command_names_a_missing_world_and_a_bad_grid(tiny_world, trained_checkpoint, tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["readout", str(trained_checkpoint), "--fit", str(tmp_path / "nowhere"), "--test", str(tiny_world)])
    assert "nowhere does not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["readout", str(trained_checkpoint), "--fit", str(tiny_world), "--test", str(tiny_world), "--grids", "1x"])
    assert "--grids" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # finer than the checkpoint's feature map: an argument error, not a traceback
        main(["readout", str(trained_checkpoint), "--fit", str(tiny_world), "--test", str(tiny_world), "--grids", "1x1", "8x8"])
    err = capsys.readouterr().err
    assert "--grids: pooling grid 8x8 has more cells than the" in err and "Traceback" not in err
