"""evaluate.py through the real eval config: metrics.json layout, report, figures, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from train_helpers import compose_config, tiny_overrides

from roadsfm.evaluation.odometry import read_pose_file
from roadsfm.evaluation.runner import evaluate
from roadsfm.inference import load_model
from roadsfm.training import train


def eval_overrides(world) -> list[str]:
    return [f"data.root={world}", "data.height=64", "data.width=160", "data.num_workers=0", "progress=false"]


def test_evaluate_writes_metrics_json_report_and_figures(tiny_world, trained_checkpoint, tmp_path):
    cfg = compose_config("eval", eval_overrides(tiny_world) + [f"ckpt_path={trained_checkpoint}"], tmp_path)
    metrics = evaluate(cfg)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["depth"]["median"]["abs_rel"] == pytest.approx(metrics["depth"]["median"]["abs_rel"])
    for mode in ("median", "height"):
        assert set(saved["depth"][mode]) >= {"abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"}
        assert saved["depth"][mode]["images"] > 0
    seq = next(iter(saved["vo"]))
    # the tiny world's test sequence is about 10 m long: no KITTI segment, said so, never reported as 0
    assert saved["vo"][seq]["none"]["t_err"] is None and "shorter" in saved["vo"][seq]["none"]["note"]
    assert saved["vo"][seq]["none"]["ate"] > 0
    assert saved["vo"][seq]["orb_vo"]["scale"]["ate"] >= 0
    # frame-to-frame errors for ours and ORB-VO, and each trajectory as a KITTI pose file on the GT's frames
    for node in (saved["vo"][seq], saved["vo"][seq]["orb_vo"]):  # ORB-VO finds no motion on the tiny world: scale 0
        assert node["steps"]["pairs"] > 0 and node["steps"]["step_scale"] >= 0 and node["steps"]["rpe_t_m"] > 0
    assert saved["vo"][seq]["steps"]["step_scale"] > 0
    assert "step scale" in (tmp_path / "report.md").read_text()
    ours, orb = (read_pose_file(tmp_path / f"poses_{seq}_{name}.txt")[0] for name in ("ours", "orb_vo"))
    assert len(ours) == len(orb) == saved["vo"][seq]["steps"]["pairs"] + 1  # the tiny drive moves every frame
    # the road-step trajectory (roadsfm.road_step): metric, on the same frames, its rotations the Pose-CNN's
    road = saved["vo"][seq]["road_step"]
    assert set(road) == {"none", "scale", "7dof", "steps"} and road["none"]["ate"] > 0
    assert 0 <= road["steps"]["road_pairs"] <= road["steps"]["pairs"]
    road_poses = read_pose_file(tmp_path / f"poses_{seq}_road_step.txt")[0]
    assert road_poses.shape == ours.shape
    assert np.allclose(road_poses[:, :3, :3], ours[:, :3, :3], atol=1e-6)
    assert "road_step" in (tmp_path / "report.md").read_text()
    # and its homography, H from the same transforms, scored beside ours on the same pairs
    hom = saved["homography"]
    assert hom["road_step"]["dense_pairs"] == hom["ours"]["dense_pairs"] > 0 and hom["road_step"]["dense_px"] >= 0
    assert np.allclose(ours[0], np.eye(4), atol=1e-9) and not np.allclose(ours[-1], np.eye(4), atol=1e-3)
    # an untrained Ground-CNN sits at the calibrated prior: its error is the suspension's tilt
    assert 0 < saved["ground"]["mean_deg"] < 5 and saved["ground"]["frames"] > 0
    prior = saved["ground"]["prior"]  # the calibrated normal training starts from, on the same frames
    assert prior["frames"] == saved["ground"]["frames"] and 0 < prior["mean_deg"] < 5
    assert saved["ground"]["mean_deg"] == pytest.approx(prior["mean_deg"], abs=0.05)  # two steps barely move it
    report = (tmp_path / "report.md").read_text()
    assert "Table 1" in report and "SIFT" in report
    assert (tmp_path / f"trajectory_{seq}.png").stat().st_size > 1000
    assert (tmp_path / f"depth_{seq}.png").is_file() and (tmp_path / f"ground_normal_{seq}.png").is_file()


def test_evaluate_on_kitti_raw_scores_eigen_depth_and_the_ground_beside_prior_and_verticals(tiny_world, trained_checkpoint, tmp_path):
    """data=kitti_raw end to end on the tiny world's raw drives (velodyne scans and road_02 masks in the
    KITTI raw layout): Eigen depth, and the ground normal against a plane fitted to the lidar road points,
    with the calibrated prior's and the vanishing point's rows on the same frames."""
    from roadsfm.data.kitti.odometry import KittiOdometryLayout
    from roadsfm.evaluation.ground import ground_normal_errors

    overrides = ["data=kitti_raw", f"data.root={tiny_world / 'raw'}", f"data.splits_dir={tiny_world / 'splits'}",
                 "data.split=synthetic", "data.test_split=synthetic", "data.height=64", "data.width=160",
                 "data.num_workers=0", "progress=false", f"ckpt_path={trained_checkpoint}", "evaluations=[depth,ground]"]
    cfg = compose_config("eval", overrides, tmp_path)
    metrics = evaluate(cfg)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["depth"]["median"]["images"] > 0 and 0 < saved["depth"]["median"]["abs_rel"] < 1
    ground = saved["ground"]
    assert "velodyne" in ground["gt"] and ground["frames"] > 0
    assert ground["prior"]["frames"] == ground["frames"] == ground["verticals"]["frames"]
    assert 0 <= ground["verticals"]["found"] <= ground["frames"]
    # the lidar plane fit is the world's exact plane to a fraction of a degree: the prior's error against it
    # is the prior's error against the exact planes of the same frames
    entries = hydra_dataset_entries(cfg)
    layout = KittiOdometryLayout(tiny_world / "odometry")
    exact = np.stack([layout.planes(f"{int(e.folder.split('_drive_')[1][:4]) - 1:02d}", "l")[e.frame, :3] for e in entries])
    at_exact = ground_normal_errors(np.tile(np.array([0.0, -1.0, 0.0]), (len(exact), 1)), exact)["mean_deg"]
    assert ground["prior"]["mean_deg"] == pytest.approx(at_exact, abs=0.3)
    assert metrics["ground"]["prior"]["mean_deg"] == pytest.approx(ground["prior"]["mean_deg"])
    report = (tmp_path / "report.md").read_text()
    assert "calibrated prior" in report and "vertical vanishing point" in report
    assert (tmp_path / "depth_eigen.png").is_file()


def hydra_dataset_entries(cfg):
    """The test split's entries of the data module cfg.data names, in evaluate.py's order."""
    import hydra

    dm = hydra.utils.instantiate(cfg.data)
    dm.prepare_data()
    return dm.dataset("test").entries


def test_evaluate_without_checkpoint_scores_the_baselines_alone(tiny_world, tmp_path):
    cfg = compose_config("eval", eval_overrides(tiny_world) + ["evaluations=[vo]"], tmp_path)
    metrics = evaluate(cfg)
    seq = next(iter(metrics["vo"]))
    assert set(metrics["vo"][seq]) == {"orb_vo"}
    assert "depth" not in metrics


def test_evaluate_rejects_unknown_evaluation(tiny_world, tmp_path):
    cfg = compose_config("eval", eval_overrides(tiny_world) + ["evaluations=[depth,speed]"], tmp_path)
    with pytest.raises(ValueError, match=r"evaluations \['speed'\] unknown"):
        evaluate(cfg)


def test_evaluate_refuses_a_road_step_downsample_below_one(tiny_world, tmp_path):
    cfg = compose_config("eval", eval_overrides(tiny_world) + ["road_step_downsample=0"], tmp_path)
    with pytest.raises(ValueError, match="road_step_downsample must be an integer >= 1"):
        evaluate(cfg)


def test_checkpoint_not_matching_its_config_is_a_clear_error(trained_checkpoint, tmp_path):
    checkpoint = torch.load(trained_checkpoint, weights_only=False)
    checkpoint["roadsfm_config"]["model"]["ground_net"] = None  # config of the ablation, weights of ours
    checkpoint["roadsfm_config"]["loss"].update(xi=0.0, road_depth=0.0, vertical=0.0, scale_mode="none")
    bad = tmp_path / "bad.ckpt"
    torch.save(checkpoint, bad)
    with pytest.raises(ValueError, match=r"bad.ckpt does not match the configured model: .*unexpected.*ground_net"):
        load_model(bad)


def test_checkpoint_from_elsewhere_is_a_clear_error(tmp_path):
    foreign = tmp_path / "foreign.ckpt"
    torch.save({"state_dict": {}}, foreign)
    with pytest.raises(ValueError, match="carries no roadsfm_config"):
        load_model(foreign)


def test_pairs_command_writes_one_pairs_file_per_sequence(tiny_world, tmp_path, capsys):
    from roadsfm.evaluation.pairs import load_pairs, main, pairs_file

    assert main(["--root", str(tiny_world / "odometry"), "--sequences", "03", "--out", str(tmp_path)]) == 0
    pairs = load_pairs(pairs_file(tmp_path, "03"))
    assert "sequence 03:" in capsys.readouterr().out
    for pair in pairs:  # 160x64 frames rarely give 50 spread inliers; any pair kept must satisfy the rule
        assert len(pair.pts_t) > 50


def test_pairs_command_names_a_missing_sequence(tiny_world, tmp_path):
    from roadsfm.evaluation.pairs import main

    with pytest.raises(SystemExit):
        main(["--root", str(tiny_world / "odometry"), "--sequences", "42", "--out", str(tmp_path)])


def test_evaluate_reports_the_xi0_ablation_beside_ours(tiny_world, trained_checkpoint, tmp_path):
    ablation_run = tmp_path / "ablation"
    train(compose_config("train", tiny_overrides(tiny_world) + ["experiment=monodepth2", "+trainer.max_steps=1"], ablation_run))
    overrides = eval_overrides(tiny_world) + [
        f"ckpt_path={trained_checkpoint}", f"ablation_ckpt_path={ablation_run / 'checkpoints' / 'last.ckpt'}",
        "evaluations=[vo]",
    ]
    metrics = evaluate(compose_config("eval", overrides, tmp_path / "eval"))
    seq = next(iter(metrics["vo"]))
    assert set(metrics["vo"][seq]) >= {"none", "scale", "7dof", "orb_vo", "monodepth2"}
    assert set(metrics["vo"][seq]["monodepth2"]) == {"scale", "7dof", "steps"}  # no metric scale without a Ground-CNN
    assert "road_step" in metrics["vo"][seq]  # ours only: the ablation has no plane to read the road with
    off = evaluate(compose_config("eval", overrides + ["road_step=false"], tmp_path / "off"))
    assert "road_step" not in off["vo"][seq] and not (tmp_path / "off" / f"poses_{seq}_road_step.txt").exists()


def test_evaluate_logs_tables_and_figures_to_wandb_offline(tiny_world, trained_checkpoint, tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "offline")
    overrides = eval_overrides(tiny_world) + [f"ckpt_path={trained_checkpoint}", "logger=wandb", "evaluations=[ground]"]
    evaluate(compose_config("eval", overrides, tmp_path))
    runs = list((tmp_path / "wandb").glob("offline-run-*"))
    assert len(runs) == 1 and any(runs[0].glob("*.wandb"))


def test_diagnose_command_writes_pose_errors_and_landscapes_of_a_checkpoint(tiny_world, trained_checkpoint, tmp_path, capsys):
    from roadsfm.evaluation.diagnose import POSE_SOURCES, main

    out = tmp_path / "diagnosis.json"
    data = [f"data.root={tiny_world}", "data.height=64", "data.width=160", "data.num_workers=0"]
    argv = ["plane", str(trained_checkpoint), *data, "--batches", "1", "--batch-size", "2", "--offsets", "-1", "0", "1"]
    assert main([*argv, "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["samples"] == 2 and result["offsets_deg"] == [-1.0, 0.0, 1.0]
    for frame in result["frames"].values():
        assert set(frame["landscape"]) == set(POSE_SOURCES)
        assert all(len(s["loss"]) == 3 and s["best_offset_deg"] in (-1.0, 0.0, 1.0) for s in frame["landscape"].values())
        assert len(frame["rotation_error_deg"]["rms"]) == 3 and frame["shift_px"]["predicted"] > 0
    printed = capsys.readouterr().out
    assert "rotation_y" in printed and "Ground-CNN: normal error" in printed
    with pytest.raises(SystemExit):
        main(["plane", str(tmp_path / "none.ckpt"), *data])
    assert "none.ckpt does not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["plane", str(trained_checkpoint), *data, "data.frame_ids=[0,-1]", "--batches", "1"])
    assert "differ from the checkpoint's [0, -1, 1]" in capsys.readouterr().err


def test_evaluate_post_process_scores_the_blended_depth_and_says_so(tiny_world, trained_checkpoint, tmp_path):
    """post_process=true: Monodepth2's flip post-processing, recorded in metrics.json and the depth table's title."""
    overrides = eval_overrides(tiny_world) + [f"ckpt_path={trained_checkpoint}", "evaluations=[depth]"]
    plain = evaluate(compose_config("eval", overrides, tmp_path / "plain"))
    processed = evaluate(compose_config("eval", overrides + ["post_process=true"], tmp_path / "pp"))
    assert plain["depth"]["post_process"] is False and processed["depth"]["post_process"] is True
    assert processed["depth"]["median"]["images"] == plain["depth"]["median"]["images"] > 0
    assert processed["depth"]["median"]["abs_rel"] != plain["depth"]["median"]["abs_rel"]
    assert json.loads((tmp_path / "pp" / "metrics.json").read_text())["depth"]["post_process"] is True
    assert "flip post-processed" in (tmp_path / "pp" / "report.md").read_text()
    assert "flip post-processed" not in (tmp_path / "plain" / "report.md").read_text()
