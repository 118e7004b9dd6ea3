"""Training through the real configs: fast_dev_run, resume, DDP, sweeps, wandb offline (bad input: test_faults.py)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import hydra
from omegaconf import OmegaConf
import pytest
import torch
from train_helpers import REPO, WeightChanges, compose_config, tiny_overrides

from roadsfm.data.synthetic.world import SequenceWorld
from roadsfm.evaluation.odometry import relative_yaw_deg
from roadsfm.geometry.pose import relative_transform
from roadsfm.training import build_model, train


def test_smoke_fast_dev_run_logs_every_loss_term(tiny_world, tmp_path):
    cfg = compose_config("train", tiny_overrides(tiny_world) + ["+trainer.fast_dev_run=true"], tmp_path)
    metrics = train(cfg)
    for key in ("train/loss", "train/loss/photometric", "train/loss/smoothness", "train/loss/homography", "val/loss"):
        assert key in metrics and torch.isfinite(torch.tensor(metrics[key])), key
    assert metrics["train/loss/homography"] > 0  # the road mask is used: never a silent zero


def test_validation_reports_ground_truth_errors_on_synthetic_world(tiny_world, tmp_path):
    cfg = compose_config("train", tiny_overrides(tiny_world) + ["trainer.max_epochs=1"], tmp_path)
    metrics = train(cfg)
    # the untrained Ground-CNN predicts the prior: the normal error is the suspension's pitch/roll, about 0-3 deg
    assert 0.0 < metrics["val/ground/normal_err_deg"] < 5.0
    assert 0.0 < metrics["val/depth/median/abs_rel"] < 2.0
    assert metrics["val/homography/grid_err_px"] > 0.0
    assert (tmp_path / "checkpoints" / "last.ckpt").is_file()


def test_resume_restores_step_epoch_and_optimizer(tiny_world, tmp_path):
    first = compose_config("train", tiny_overrides(tiny_world) + ["+trainer.max_steps=2"], tmp_path / "a")
    train(first)
    last = tmp_path / "a" / "checkpoints" / "last.ckpt"
    assert torch.load(last, weights_only=False)["global_step"] == 2
    second = compose_config(
        "train", tiny_overrides(tiny_world) + ["trainer.max_epochs=2", f"ckpt_path={last}"], tmp_path / "b"
    )
    train(second)
    resumed = torch.load(tmp_path / "b" / "checkpoints" / "last.ckpt", weights_only=False)
    assert resumed["global_step"] == 4 and resumed["epoch"] == 1
    adam_steps = {float(s["step"]) for s in resumed["optimizer_states"][0]["state"].values()}
    assert adam_steps == {4.0}  # 2 if the optimizer had restarted


@pytest.mark.parametrize("warmup, ground_changes", [(100, False), (0, True)])
def test_ground_warmup_holds_the_ground_cnn_while_pose_and_depth_train(tiny_world, tmp_path, warmup, ground_changes):
    # without E_v, which trains the Ground-CNN in the warm-up too (tests/test_verticals.py)
    overrides = tiny_overrides(tiny_world) + [
        "+trainer.max_steps=2", f"model.ground_warmup_steps={warmup}", "loss.vertical=0",
        "+callbacks.weight_changes._target_=train_helpers.WeightChanges",
    ]
    train(compose_config("train", overrides, tmp_path))
    changed = WeightChanges.last
    assert changed["depth_net"] and changed["pose_net"]
    assert changed["ground_net"] is ground_changes


def test_a_ground_cnn_pooling_grid_trains_and_comes_back_from_its_checkpoint(tiny_world, tmp_path):
    from roadsfm.inference import load_model

    overrides = tiny_overrides(tiny_world) + ["+trainer.max_steps=1", "model.ground_net.pool_grid=[1,2]"]
    train(compose_config("train", overrides, tmp_path))
    model, _ = load_model(tmp_path / "checkpoints" / "last.ckpt")
    assert model.ground_net.pool_grid == (1, 2)
    assert model.ground_net.head[0].in_features == 2 * model.ground_net.encoder.num_ch_enc[-1]
    with torch.no_grad():
        assert model.ground_net(torch.rand(1, 3, 64, 160))["normal"].shape == (1, 3)


def test_last_checkpoint_holds_the_latest_weights_even_without_a_new_best(tiny_world, tmp_path):
    # monitoring `epoch` in min mode: the first epoch stays the best, so only last.ckpt follows training
    overrides = tiny_overrides(tiny_world) + [
        "trainer.max_epochs=2", "callbacks.model_checkpoint.monitor=epoch", "callbacks.model_checkpoint.mode=min",
        "callbacks.model_checkpoint.save_top_k=1",
    ]
    train(compose_config("train", overrides, tmp_path))
    checkpoints = tmp_path / "checkpoints"
    last = torch.load(checkpoints / "last.ckpt", weights_only=False)
    assert (last["global_step"], last["epoch"]) == (4, 1)
    best = [p for p in checkpoints.glob("*.ckpt") if p.name != "last.ckpt"]
    assert len(best) == 1 and torch.load(best[0], weights_only=False)["global_step"] == 2


def test_weight_averaging_trains_the_real_model_and_its_checkpoint_serves_the_average(tiny_world, tmp_path):
    from roadsfm.inference import load_model

    overrides = tiny_overrides(tiny_world) + [
        "trainer.max_epochs=2", "+trainer.max_steps=3", "+callbacks.weight_averaging._target_=roadsfm.averaging.WeightEMA",
        "+callbacks.weight_averaging.warmup=2",  # decay 2/3, 3/4: the average lags the weights visibly
    ]
    train(compose_config("train", overrides, tmp_path))
    path = tmp_path / "checkpoints" / "last.ckpt"
    checkpoint = torch.load(path, weights_only=False)
    assert checkpoint["global_step"] == 3 and checkpoint["averaging_state"]["n_averaged"] == 3
    trained, average = checkpoint["current_model_state"], checkpoint["state_dict"]
    assert trained.keys() == average.keys()
    lagging = [k for k in trained if trained[k].is_floating_point() and not torch.equal(trained[k], average[k])]
    assert any(k.startswith("depth_net.") for k in lagging) and any(k.startswith("pose_net.") for k in lagging)
    model, _ = load_model(path)  # evaluate.py, predict.py and export.py: the average
    assert all(torch.equal(v, average[k]) for k, v in model.state_dict().items())
    model, _ = load_model(path, weights="trained")  # evaluate.py weights=trained
    assert all(torch.equal(v, trained[k]) for k, v in model.state_dict().items())
    with pytest.raises(ValueError, match="weights must be one of averaged, trained, got 'raw'"):
        load_model(path, weights="raw")


def test_the_averaged_copy_of_the_quickstart_model_is_made_with_its_compiled_loss(tmp_path):
    from torch.optim.swa_utils import AveragedModel

    cfg = compose_config("train", ["experiment=quickstart"], tmp_path)
    model = build_model(cfg)
    assert cfg.model.compile_photometric  # the quickstart compiles its fused photometric loss (lazily)
    copy = AveragedModel(model, use_buffers=True)  # what WeightAveraging makes at the start of fit
    assert sum(p.numel() for p in copy.module.parameters()) == sum(p.numel() for p in model.parameters())


def test_ddp_spawn_two_cpu_processes(tiny_world, tmp_path):
    overrides = tiny_overrides(tiny_world) + [
        "trainer=ddp",
        "trainer.accelerator=cpu",
        "trainer.devices=2",
        "trainer.strategy=ddp_spawn",
        "+trainer.max_steps=2",  # DDP reports unused parameters at the second step
        "model.ground_warmup_steps=5",  # a held Ground-CNN must still take part in DDP's gradient reduction
        "model.ground_net.learn_mounting=true",  # ... also while E_v trains its mounting alone (module._ground)
    ]
    cfg = compose_config("train", overrides, tmp_path)
    metrics = train(cfg)
    assert torch.isfinite(torch.tensor(metrics["train/loss"]))
    assert (tmp_path / "checkpoints" / "last.ckpt").is_file()


def test_two_point_multirun_sweep_writes_one_run_per_job(tiny_world, tmp_path):
    # As a user runs it: no hydra.sweep.dir or paths override, from the folder the logs should go under (the
    # sweeper resolves hydra.sweep.dir = paths.log_dir/... before any job, when no `hydra:` resolver works).
    cmd = [sys.executable, str(REPO / "train.py"), "-m", "loss.xi=0,0.1", *tiny_overrides(tiny_world),
           "+trainer.fast_dev_run=true"]
    env = {k: v for k, v in os.environ.items() if k != "PROJECT_ROOT"} | {"WANDB_MODE": "offline"}
    result = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr[-3000:]
    sweeps = list((tmp_path / "logs" / "train" / "multiruns").iterdir())
    assert len(sweeps) == 1
    jobs = sorted(p for p in sweeps[0].iterdir() if p.is_dir() and p.name.isdigit())
    assert [j.name for j in jobs] == ["0", "1"]
    xis = [(j / ".hydra" / "overrides.yaml").read_text() for j in jobs]
    assert "loss.xi=0" in xis[0] and "loss.xi=0.1" in xis[1]
    assert all((j / "train.log").stat().st_size > 0 for j in jobs)  # each job ran and logged into its own folder


def test_wandb_offline_writes_a_run_without_account(tiny_world, tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.delenv("WANDB_API_KEY", raising=False)
    monkeypatch.setenv("NETRC", str(tmp_path / "no-netrc"))
    cfg = compose_config("train", tiny_overrides(tiny_world) + ["logger=wandb", "+trainer.max_steps=1"], tmp_path)
    assert cfg.logger.wandb.offline is True
    train(cfg)
    runs = list((tmp_path / "wandb").glob("offline-run-*"))
    assert len(runs) == 1 and any(runs[0].glob("*.wandb"))


def test_paper_kitti_experiment_has_the_papers_settings(tmp_path):
    cfg = compose_config("train", ["experiment=paper_kitti", "data.root=/kitti", "data.splits_dir=/splits"], tmp_path)
    assert (cfg.loss.mu, cfg.loss["lambda"], cfg.loss.xi, cfg.loss.alpha) == (1.0, 0.001, 0.1, 0.85)
    assert cfg.optim.optimizer.lr == 1e-4 and cfg.data.batch_size == 8 and cfg.trainer.max_epochs == 20
    assert (cfg.data.width, cfg.data.height) == (640, 192)
    # Monodepth2's initialisation and the Ground-CNN trained from the first step
    model = cfg.model
    assert model.ground_warmup_steps == 0 and model.depth_net.init_depth is None
    assert model.pose_net.output_scale == 0.01 and model.pose_net.translation_scale is None


def test_quickstart_experiment_builds_the_metric_start(tmp_path):
    cfg = compose_config("train", ["experiment=quickstart"], tmp_path)
    model = build_model(cfg)
    assert model.ground_warmup_steps == 300 and model.loss_settings.xi == 0.1 and cfg.optim.optimizer.lr == 1e-4
    assert model.pose_net.decoder.scale.tolist() == pytest.approx([0.1] * 3 + [5.0] * 3)
    assert model.ground_net.residual_scale.tolist() == pytest.approx([0.005, 0.005, 0.5])
    assert model.ground_net.pool_grid == (1, 4)  # the paper's global pooling is conf/model's default
    with torch.no_grad():
        depth = model.depth_net.disp_to_depth(model.depth_net(torch.rand(1, 3, 96, 320))[0])
    assert 5.0 < float(depth.median()) < 20.0


def test_the_pose_nets_coarser_input_is_one_override_away_and_off_by_default(tmp_path):
    assert build_model(compose_config("train", ["experiment=quickstart"], tmp_path / "a")).pose_net.input_downsample == 1
    cfg = compose_config("train", ["experiment=quickstart", "model.pose_net.input_downsample=2"], tmp_path / "b")
    assert build_model(cfg).pose_net.input_downsample == 2


def test_the_quickstart_ends_within_a_20_minute_budget_for_the_whole_command(tmp_path):
    cfg = compose_config("train", ["experiment=quickstart"], tmp_path)
    assert cfg.trainer.max_time is None  # Lightning's Timer would count the training loop alone
    budget = hydra.utils.instantiate(cfg.callbacks.time_budget)
    assert budget.total_s == 20 * 60 and budget.margin_s == 20.0


def test_weight_averaging_is_one_override_away_and_off_in_the_quickstart(tmp_path):
    from roadsfm.averaging import WeightEMA

    quick = compose_config("train", ["experiment=quickstart"], tmp_path / "q")
    assert "weight_averaging" not in quick.callbacks  # measured and not kept (BENCHMARKS.md, issue 9 C)
    cfg = compose_config("train", ["experiment=quickstart", "+callbacks.weight_averaging._target_=roadsfm.averaging.WeightEMA"],
                         tmp_path / "a")
    ema = hydra.utils.instantiate(cfg.callbacks.weight_averaging)
    assert isinstance(ema, WeightEMA) and (ema.warmup, ema.max_decay) == (10.0, 0.999)


def test_a_spent_time_budget_stops_a_real_run_after_one_step_with_a_checkpoint(tiny_world, tmp_path, caplog):
    import logging

    budget = ["+callbacks.time_budget._target_=roadsfm.budget.TimeBudget", "+callbacks.time_budget.total=1",
              "+callbacks.time_budget.margin_s=0.5", "+callbacks.time_budget.since=job", "trainer.max_epochs=3"]
    cfg = compose_config("train", tiny_overrides(tiny_world) + budget, tmp_path)
    with caplog.at_level(logging.INFO, logger="roadsfm"):
        metrics = train(cfg)
    assert torch.load(tmp_path / "checkpoints" / "last.ckpt", weights_only=False)["global_step"] == 1
    assert "val/loss" in metrics  # the final validation ran
    assert any(r.getMessage().startswith("time budget: stopping after step 1") for r in caplog.records)


def test_long_experiment_is_the_quickstart_for_longer_with_step_checkpoints(tmp_path):
    quick = compose_config("train", ["experiment=quickstart"], tmp_path / "q")
    long = compose_config("train", ["experiment=long"], tmp_path / "l")
    for group in ("model", "optim"):
        assert long[group] == quick[group], group
    # and E_c with E_a, which the quickstart's 300 steps leave out (BENCHMARKS.md, issue 9 D, long45)
    long_loss = OmegaConf.to_container(long.loss)
    assert (long_loss.pop("vehicle_contact"), long_loss.pop("height_prior")) == (0.1, 0.1)
    assert long_loss == {k: v for k, v in OmegaConf.to_container(quick.loss).items()
                         if k not in ("vehicle_contact", "height_prior")}
    assert long.data.vehicle_masks is True and quick.data.vehicle_masks is False
    # the same kind of world (another seed) with eight times the training drives (the Pose-CNN's step length and yaw
    # need the roads' variety)
    assert list(long.data.world.train_frames) == [60] * 80 and not quick.data.world
    long_data = OmegaConf.to_container(long.data)
    long_data["world"] = {}
    assert long_data == OmegaConf.to_container(quick.data)
    assert long.trainer.max_time is None and long.trainer.precision == quick.trainer.precision
    assert hydra.utils.instantiate(long.callbacks.time_budget).total_s == 2.5 * 3600
    every = hydra.utils.instantiate(long.callbacks.step_checkpoint)
    assert every._every_n_train_steps == 1000 and every.save_top_k == -1
    assert long.callbacks.step_checkpoint.dirpath == str(tmp_path / "l" / "checkpoints")
    decay = hydra.utils.instantiate(long.callbacks.budget_decay)
    assert (decay.at, decay.gamma) == (0.9, 0.1) and "budget_decay" not in quick.callbacks


def test_long_experiments_training_drives_turn_right_as_often_as_left(tmp_path):
    """experiment=long's world is chosen for its turns: its eighty drives turn right on about as many frame pairs as
    left (within 6 %), where the quickstart's seed with forty drives turned left on 43 % more (BENCHMARKS.md, issue 9 D)."""
    world = hydra.utils.instantiate(compose_config("train", ["experiment=long"], tmp_path).data).world_config()
    right = left = 0
    for index in world.split_sequences()["train"]:
        poses = SequenceWorld(world, index, world.all_frames[index]).trajectory.world_T_cam
        yaw = relative_yaw_deg(relative_transform(poses[1:], poses[:-1])[:, :3, :3])  # camera i + 1 in camera i
        right, left = right + int((yaw > 0.3).sum()), left + int((yaw < -0.3).sum())
    assert right > 750 and left > 750 and abs(right - left) <= 0.06 * max(right, left), (right, left)


def test_slurm_launcher_config_composes(tmp_path):
    from hydra.core.hydra_config import HydraConfig

    compose_config("train", ["hydra/launcher=slurm", "trainer=ddp", "trainer.devices=4"], tmp_path)
    launcher = HydraConfig.get().launcher
    assert launcher._target_.startswith("hydra_plugins.hydra_submitit_launcher")
    assert launcher.tasks_per_node == 4 and launcher.gpus_per_node == 4
