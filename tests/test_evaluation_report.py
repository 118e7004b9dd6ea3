"""Tables in the paper's layout, metrics.json (nested keys, atomic writes) and the figures (smoke tests:
each writes a readable PNG)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from roadsfm.evaluation import report
from roadsfm.evaluation.metrics_io import get_metric, read_metrics_json, set_metric, write_metrics_json
from roadsfm.evaluation.scenes import make_road_pair

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def sample_metrics() -> dict:
    m: dict = {}
    for mode, abs_rel in (("median", 0.111), ("height", 0.128)):
        for k, v in dict(abs_rel=abs_rel, sq_rel=0.8, rmse=4.7, rmse_log=0.19, a1=0.88, a2=0.96, a3=0.98, images=697).items():
            set_metric(m, f"depth.{mode}.{k}", v)
    set_metric(m, "depth.median.ratio_median", 30.1)
    set_metric(m, "depth.median.ratio_std", 0.09)
    set_metric(m, "vo.09.none", {"t_err": 5.11, "r_err": 2.12, "ate": 20.0})
    set_metric(m, "vo.09.7dof", {"t_err": 4.0, "r_err": 2.12, "ate": 10.0})
    set_metric(m, "vo.10.none", {"t_err": 5.19, "r_err": 2.62, "ate": 9.0})
    set_metric(m, "vo.09.orb_vo.scale", {"t_err": 14.0, "r_err": 3.06, "ate": 50.0})
    set_metric(m, "vo.10.orb_vo.scale", {"t_err": None, "r_err": None, "ate": 1.0, "note": "no segment: too short"})
    for method, e in (("ours", 0.5), ("orb", 1.9), ("sift", 1.2)):
        set_metric(m, f"homography.{method}", {"mean_px": e, "median_px": e / 2, "pairs": 120})
    set_metric(m, "ground", {"mean_deg": 1.12, "median_deg": 0.9, "frames": 400})
    return m


def test_tables_hold_both_depth_scale_modes_with_their_numbers():
    text = report.format_tables(sample_metrics())
    median = next(line for line in text.splitlines() if "median scaling" in line)
    height = next(line for line in text.splitlines() if "predicted camera height" in line)
    assert "| 0.111 |" in median and "30.100 ± 0.090" in median
    assert "| 0.128 |" in height


def test_vo_table_has_a_row_per_method_and_alignment_and_columns_per_sequence():
    lines = report.format_tables(sample_metrics()).splitlines()
    header = next(line for line in lines if line.startswith("| method | 09 t_err"))
    assert "10 t_err %" in header
    ours = next(line for line in lines if line.startswith("| ours, metric"))
    orb = next(line for line in lines if line.startswith("| ORB-VO, scale-aligned"))
    assert "| 5.11 | 2.12 |" in ours and "| 5.19 | 2.62 |" in ours
    assert "| 14.00 | 3.06 |" in orb and "| – | – |" in orb  # no segments on 10: shown empty, not 0
    assert "no segment: too short" in "\n".join(lines)


def test_homography_table_says_sift_stands_in_for_surf():
    text = report.format_tables(sample_metrics())
    assert "| ORB + RANSAC | 1.900 | 0.950 |" in text
    assert "SIFT stands in" in text or "stands in for the paper's SURF" in text


def test_ground_table_splits_the_error_into_pitch_and_roll():
    tilt = {"bias_deg": 0.56, "rmse_deg": 0.77, "error_std_deg": 0.53, "pred_std_deg": 0.15, "gt_std_deg": 0.61, "corr": 0.64}
    prior = {"mean_deg": 0.58, "median_deg": 0.55, "frames": 999, "offset_removed_mean_deg": 0.58}
    text = report.format_tables({"ground": {"mean_deg": 0.68, "median_deg": 0.63, "frames": 999, "offset_removed_mean_deg": 0.53,
                                            "pitch": tilt, "roll": dict(tilt, corr=None), "prior": prior}})
    assert "| ours | 0.68 | 0.63 | 999 | 0.53 |" in text
    assert "| calibrated prior (training starts here) | 0.58 | 0.55 | 999 | 0.58 |" in text
    assert "| pitch | 0.56 | 0.77 | 0.53 | 0.15 / 0.61 | 0.64 |" in text and "| roll | 0.56 | 0.77 | 0.53 | 0.15 / 0.61 | – |" in text


def test_tables_leave_out_missing_evaluations():
    text = report.format_tables({"ground": {"mean_deg": 1.0, "median_deg": 1.0, "frames": 3}})
    assert "Ground normal" in text and "Table 1" not in text and "Table 2" not in text


def test_metrics_json_is_nested_and_plain(tmp_path):
    m = sample_metrics()
    set_metric(m, "depth.median.abs_rel", np.float32(0.25))
    set_metric(m, "ground.frames", np.int64(7))
    set_metric(m, "vo.09.scale.t_err", float("nan"))
    path = write_metrics_json(tmp_path / "metrics.json", m)
    raw = json.loads(path.read_text())
    assert raw["depth"]["median"]["abs_rel"] == pytest.approx(0.25)
    assert raw["ground"]["frames"] == 7 and raw["vo"]["09"]["scale"]["t_err"] is None
    assert get_metric(read_metrics_json(path), "homography.orb.pairs") == 120
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


def test_setting_a_key_below_a_value_is_an_error():
    with pytest.raises(ValueError, match="already holds a value"):
        set_metric({"ground": 1.0}, "ground.mean_deg", 2.0)


def _is_png(path, min_bytes=5000):
    data = path.read_bytes()
    return data[:8] == PNG_MAGIC and len(data) > min_bytes


@pytest.fixture(scope="module")
def road():
    return make_road_pair(320, 96, seed=1)


def test_smoke_trajectory_figure(tmp_path):
    t = np.linspace(0, 2 * np.pi, 200)
    gt = np.tile(np.eye(4), (200, 1, 1))
    gt[:, 0, 3], gt[:, 2, 3] = 100 * np.sin(t), 100 * (1 - np.cos(t))
    ours = gt.copy()
    ours[:, 0, 3] *= 1.05
    assert _is_png(report.plot_trajectories(gt, {"ours": ours, "orb_vo": ours * 0.9}, tmp_path / "traj.png"))


def test_smoke_homography_figures(tmp_path, road):
    rng = np.random.default_rng(0)
    v, u = np.nonzero(road.road_mask_t)
    pick = rng.choice(len(u), 60, replace=False)
    pts_t = np.stack([u[pick], v[pick]], 1).astype(float)
    from roadsfm.evaluation.homography import apply_homography

    pts_s = apply_homography(road.H, pts_t)
    Hs = {"ours": road.H, "orb": road.H @ np.array([[1, 0, 2.0], [0, 1, 1.0], [0, 0, 1]])}
    assert _is_png(report.plot_homography_points(road.image_s, pts_t, pts_s, Hs, tmp_path / "fig3.png"))
    assert _is_png(report.plot_homography_error_maps(road.image_t, road.image_s, road.road_mask_t, Hs, tmp_path / "fig4.png"))
    errs = {"ours": rng.gamma(2, 0.3, 50), "orb": rng.gamma(2, 1.0, 50)}
    assert _is_png(report.plot_reprojection_errors(errs, tmp_path / "fig6.png"))


def test_smoke_normal_and_depth_figures(tmp_path, road):
    normals = {"ours": np.array([0.01, -1.0, 0.02])}
    assert _is_png(report.plot_normal_arrows(road.image_t, road.K, (road.normal, road.height), normals, tmp_path / "fig5.png"))
    depth = np.tile(np.linspace(80, 3, 96)[:, None], (1, 320))
    assert _is_png(report.plot_depth_maps([road.image_t], [depth], tmp_path / "depth.png"))
