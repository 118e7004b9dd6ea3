"""The fault catalogue: each bad input or accident a user can meet, and what the project does about it.

Every case checks that the error names the file or config key at fault, and, where something was already
written (a checkpoint, a run folder), that it is still there and readable. README.md ("What you can rely
on") summarises this file.

| fault                                       | expected                                                     |
| ------------------------------------------- | ------------------------------------------------------------ |
| bad config value (loss, model, callbacks)   | ValueError naming the key and the allowed values             |
| missing data root                           | error naming the folder                                      |
| checkpoint missing / truncated / corrupt    | FileNotFoundError / ValueError naming the file               |
| checkpoint of another architecture          | ValueError naming the file and the mismatching weights       |
| missing or corrupt frame, calib file, mask  | MissingFileError / DatasetError / CalibError naming the file |
| pose file with wrong rows                   | PoseFileError naming the file and the line                   |
| non-finite loss                             | FloatingPointError naming the step and the term (or skip)    |
| disk full while checkpointing               | OSError naming the checkpoint; previous last.ckpt loadable   |
| a write killed midway                       | old last.ckpt whole; the next write removes the temporary   |
| SIGKILL mid-epoch                           | resume from last.ckpt loses at most every_n_train_steps      |
| SIGTERM / SIGUSR1 mid-epoch                 | last.ckpt at that step, training returns normally            |
| the same sent to the loader workers too     | the same (as scancel signals every process of the job)       |
"""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from lightning.pytorch import Callback
from train_helpers import REPO, compose_config, tiny_overrides

from roadsfm.bench import make_batch
from roadsfm.checkpoint import AtomicCheckpointIO, load_checkpoint
from roadsfm.training import build_model, train


# ---------------------------------------------------------------------------- config
@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("loss.scale_mode=metric", "loss.scale_mode must be one of"),
        ("loss.xi=-0.1", "loss.xi must be a finite number >= 0"),
        ("model.nonfinite=ignore", "nonfinite must be one of"),
        ("model.frame_ids=[1,0]", "frame_ids must start with the target 0"),
    ],
)
def test_bad_model_config_is_a_clear_error(tiny_world, tmp_path, override, message):
    cfg = compose_config("train", tiny_overrides(tiny_world) + [override], tmp_path)
    with pytest.raises(Exception, match=message):
        build_model(cfg)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("callbacks.last_checkpoint.every_n_train_steps=0", r"callbacks.last_checkpoint.every_n_train_steps must be"),
        ("callbacks.progress_bar.every_n_steps=0", r"callbacks.progress_bar.every_n_steps must be"),
    ],
)
def test_bad_callback_config_is_a_clear_error(tiny_world, tmp_path, override, message):
    overrides = [o for o in tiny_overrides(tiny_world) if o != "~callbacks.progress_bar"] + [override]
    with pytest.raises(Exception, match=message):
        train(compose_config("train", overrides, tmp_path))


def test_missing_data_root_is_a_clear_error(tmp_path):
    missing = tmp_path / "no_such_world"
    cfg = compose_config("train", tiny_overrides(missing) + ["data.generate=false"], tmp_path)
    with pytest.raises(Exception, match="no_such_world"):
        train(cfg)


# ---------------------------------------------------------------------------- checkpoints
def small_checkpoint(path: Path) -> Path:
    torch.save({"state_dict": {"w": torch.arange(1000.0)}, "global_step": 7}, path)
    return path


def test_missing_checkpoint_names_the_file(tiny_world, tmp_path):
    cfg = compose_config("train", tiny_overrides(tiny_world) + [f"ckpt_path={tmp_path / 'gone.ckpt'}"], tmp_path)
    with pytest.raises(FileNotFoundError, match="gone.ckpt"):
        train(cfg)


@pytest.mark.parametrize("damage", ["truncated", "zeroed", "text"])
def test_broken_checkpoint_is_an_error_naming_the_file(tmp_path, damage):
    path = small_checkpoint(tmp_path / "last.ckpt")
    data = path.read_bytes()
    if damage == "truncated":  # a copy cut short
        path.write_bytes(data[: len(data) // 2])
    elif damage == "zeroed":  # a block of the file lost
        path.write_bytes(data[:100] + bytes(len(data) - 200) + data[-100:])
    else:
        path.write_text("version https://git-lfs.github.com/spec/v1\n")  # an LFS pointer, not the file
    with pytest.raises(ValueError, match=r"checkpoint .*last\.ckpt is truncated or corrupt"):
        load_checkpoint(path)


def test_checkpoint_without_weights_names_the_file(tmp_path):
    path = tmp_path / "other.ckpt"
    torch.save({"weights": torch.ones(2)}, path)
    with pytest.raises(ValueError, match=r"other\.ckpt is not a Lightning checkpoint"):
        load_checkpoint(path)


def test_checkpoint_of_another_architecture_names_file_and_weights(tiny_world, tmp_path):
    ablation = compose_config("train", tiny_overrides(tiny_world) + ["experiment=monodepth2"], tmp_path / "md2")
    ckpt = tmp_path / "md2.ckpt"
    torch.save({"state_dict": build_model(ablation).state_dict(), "epoch": 0, "global_step": 0}, ckpt)
    cfg = compose_config("train", tiny_overrides(tiny_world) + [f"ckpt_path={ckpt}"], tmp_path / "ours")
    with pytest.raises(ValueError, match=r"md2\.ckpt does not match the configured model: .*missing.*ground_net"):
        train(cfg)
    assert ckpt.is_file()


def test_failed_write_leaves_the_previous_checkpoint_intact(tmp_path, monkeypatch):
    path = tmp_path / "last.ckpt"
    io = AtomicCheckpointIO()
    io.save_checkpoint({"state_dict": {"w": torch.ones(3)}}, path)

    def disk_full(obj, f, *args, **kwargs):
        f.write(b"half a checkpoint")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(torch, "save", disk_full)
    with pytest.raises(OSError, match=r"could not write checkpoint .*last\.ckpt .*No space left.*previous last\.ckpt is intact"):
        io.save_checkpoint({"state_dict": {"w": torch.zeros(3)}}, path)
    monkeypatch.undo()
    assert torch.equal(load_checkpoint(path)["state_dict"]["w"], torch.ones(3))
    assert [p.name for p in tmp_path.iterdir()] == ["last.ckpt"]  # no half-written temporary left


def test_disk_full_during_training_stops_it_and_keeps_the_last_good_checkpoint(tiny_world, tmp_path, monkeypatch):
    # last.ckpt every step; the disk fills after the first write: the step-1 checkpoint survives
    real_save = torch.save
    writes = []

    def fills_up(obj, f, *args, **kwargs):
        if isinstance(obj, dict) and "optimizer_states" in obj and writes:
            f.write(b"\0" * 1024)
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        writes.append(obj.get("global_step") if isinstance(obj, dict) else None)
        return real_save(obj, f, *args, **kwargs)

    monkeypatch.setattr(torch, "save", fills_up)
    overrides = tiny_overrides(tiny_world) + ["+trainer.max_steps=2", "callbacks.last_checkpoint.every_n_train_steps=1",
                                              "trainer.limit_train_batches=4"]
    cfg = compose_config("train", overrides, tmp_path)
    with pytest.raises(OSError, match=r"could not write checkpoint .*last\.ckpt.*previous last\.ckpt is intact"):
        train(cfg)
    monkeypatch.undo()
    checkpoints = tmp_path / "checkpoints"
    assert load_checkpoint(checkpoints / "last.ckpt")["global_step"] == 1
    assert sorted(p.name for p in checkpoints.iterdir()) == ["last.ckpt"]


def test_the_temporary_of_a_killed_write_is_removed_by_the_next_write(tmp_path):
    stale = tmp_path / ".last.ckpt.k1ll3d.tmp"  # what atomic_path leaves when SIGKILL lands mid-write
    stale.write_bytes(b"\0" * 4096)
    AtomicCheckpointIO().save_checkpoint({"state_dict": {"w": torch.ones(2)}}, tmp_path / "last.ckpt")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["last.ckpt"]


def test_sigusr1_stays_lightnings_under_slurm_auto_requeue(tmp_path):
    from types import SimpleNamespace

    from lightning.fabric.plugins.environments import LightningEnvironment, SLURMEnvironment

    from roadsfm.checkpoint import LastCheckpoint

    before = signal.getsignal(signal.SIGUSR1)
    callback = LastCheckpoint(tmp_path, every_n_train_steps=10)
    slurm = SimpleNamespace(global_step=0, strategy=SimpleNamespace(cluster_environment=SLURMEnvironment(auto_requeue=True)))
    callback.on_train_start(slurm, None)
    assert signal.getsignal(signal.SIGUSR1) == before  # Lightning's hpc checkpoint + requeue handles it
    plain = SimpleNamespace(global_step=0, strategy=SimpleNamespace(cluster_environment=LightningEnvironment()))
    callback.on_train_start(plain, None)
    assert signal.getsignal(signal.SIGUSR1) == callback._on_sigusr1
    callback.teardown(plain, None, "fit")
    assert signal.getsignal(signal.SIGUSR1) == before


# ---------------------------------------------------------------------------- data
def test_missing_frame_names_the_file(tmp_path):
    from roadsfm.data.io import MissingFileError, read_image

    with pytest.raises(MissingFileError, match=r"000042\.png"):
        read_image(tmp_path / "image_2" / "000042.png")


def test_corrupt_frame_names_the_file(tmp_path):
    from roadsfm.data.io import DatasetError, read_image

    path = tmp_path / "000001.png"
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + b"not really")
    with pytest.raises(DatasetError, match=r"000001\.png"):
        read_image(path)


def test_corrupt_mask_names_the_file(tmp_path):
    from roadsfm.data.io import DatasetError, read_mask

    path = tmp_path / "road_000001.png"
    path.write_bytes(b"")
    with pytest.raises(DatasetError, match=r"road_000001\.png"):
        read_mask(path)


def test_calib_file_without_a_matrix_names_the_file_and_key(tmp_path):
    from roadsfm.data.kitti.calib import CalibError, read_odometry_calib

    path = tmp_path / "calib.txt"
    path.write_text("P0: 1 0 0 0 0 1 0 0 0 0 1 0\n")  # P1..P3 missing
    with pytest.raises(CalibError, match=r"calib\.txt.*P[123]"):
        read_odometry_calib(path).K(2)


def test_pose_file_with_a_short_row_names_the_file_and_line(tmp_path):
    from roadsfm.evaluation.odometry import PoseFileError, read_pose_file

    path = tmp_path / "09.txt"
    row = " ".join(str(v) for v in np.eye(4)[:3].flatten())
    path.write_text(f"{row}\n{row}\n1 0 0 0 0 1\n")
    with pytest.raises(PoseFileError, match=r"09\.txt.*line 3"):
        read_pose_file(path)


# ---------------------------------------------------------------------------- training
def test_nonfinite_loss_stops_naming_step_and_term(tiny_world, tmp_path):
    model = build_model(compose_config("train", tiny_overrides(tiny_world), tmp_path))
    batch = make_batch(2, 64, 160)
    batch["image"][:, 1] = float("nan")
    with pytest.raises(FloatingPointError, match=r"global step 0 .*photometric = nan.*model\.nonfinite=skip"):
        model.training_step(batch, 0)


def test_nonfinite_loss_skips_batch_when_configured(tiny_world, tmp_path):
    model = build_model(compose_config("train", tiny_overrides(tiny_world) + ["model.nonfinite=skip"], tmp_path))
    batch = make_batch(2, 64, 160)
    batch["image"][:, 1] = float("nan")
    assert model.training_step(batch, 0) is None


@pytest.mark.parametrize("policy", ["raise", "skip"])
def test_nonfinite_gradient_with_a_finite_loss_never_reaches_the_weights(tiny_world, tmp_path, policy):
    # a finite loss can have a NaN gradient (a masked-out 0 * inf); Adam would write it into the weights
    model = build_model(compose_config("train", tiny_overrides(tiny_world) + [f"model.nonfinite={policy}"], tmp_path))
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    batch = make_batch(2, 64, 160)
    loss = model.training_step(batch, 0)
    assert bool(torch.isfinite(loss))
    loss.backward()
    model.on_before_optimizer_step(optimizer)  # finite gradients pass untouched
    weight = next(model.depth_net.parameters())
    assert weight.grad is not None
    before = {k: v.clone() for k, v in model.state_dict().items()}
    weight.grad.view(-1)[0] = float("nan")
    if policy == "raise":
        with pytest.raises(FloatingPointError, match=r"non-finite gradient at global step 0 .* in depth_net \(set model\.nonfinite=skip"):
            model.on_before_optimizer_step(optimizer)
        return
    with pytest.warns(UserWarning, match=r"non-finite gradient .* in depth_net: optimizer step skipped"):
        model.on_before_optimizer_step(optimizer)
    optimizer.step()
    assert all(torch.equal(v, before[k]) for k, v in model.state_dict().items())


class SignalAtStep(Callback):
    """Sends this process a signal once training reaches step `at` (as `kill` from outside would)."""

    signum = signal.SIGTERM
    at = 2

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if trainer.global_step == SignalAtStep.at:
            os.kill(os.getpid(), SignalAtStep.signum)
            time.sleep(0.1)  # the handler runs in the main thread at the next bytecode


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGUSR1])
def test_stop_signal_mid_epoch_writes_last_ckpt_and_returns(tiny_world, tmp_path, monkeypatch, signum):
    monkeypatch.setattr(SignalAtStep, "signum", signum)
    before = signal.getsignal(signal.SIGUSR1)
    overrides = tiny_overrides(tiny_world) + [
        "trainer.limit_train_batches=6", "+trainer.max_steps=4", "callbacks.last_checkpoint.every_n_train_steps=100",
        "+callbacks.signal_at_step._target_=test_faults.SignalAtStep",
    ]
    train(compose_config("train", overrides, tmp_path))  # returns: a signal is a clean stop, not a crash
    last = load_checkpoint(tmp_path / "checkpoints" / "last.ckpt")
    assert (last["global_step"], last["epoch"]) == (2, 0)  # written at the step the signal arrived, mid-epoch
    assert signal.getsignal(signal.SIGUSR1) == before  # handlers are given back after training


def _plain_progress_steps(line: str) -> int | None:
    # roadsfm.progress.PlainProgressBar: "... epoch 1/... step 7/12 loss ..."
    if "roadsfm.progress" not in line or " step " not in line:
        return None
    token = line.split(" step ", 1)[1].split()[0]
    return int(token.split("/")[0]) if token.split("/")[0].isdigit() else None


def test_sigkill_mid_epoch_then_resume_reaches_max_steps_losing_at_most_n_steps(tiny_world, tmp_path):
    every, max_steps, kill_after = 2, 8, 5  # 3 steps an epoch: killed in epoch 1, after the step-4 checkpoint
    overrides = [o for o in tiny_overrides(tiny_world) if o != "~callbacks.progress_bar"] + [
        "trainer.limit_train_batches=3", f"+trainer.max_steps={max_steps}", "trainer.max_epochs=-1",
        f"callbacks.last_checkpoint.every_n_train_steps={every}", "callbacks.progress_bar.every_n_steps=1",
        "optim.scheduler.step_size=1", "optim.scheduler.gamma=0.5",  # the LR halves every epoch
    ]
    first = tmp_path / "first"
    env = {**os.environ, "WANDB_MODE": "disabled", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "train.py", *overrides, f"hydra.run.dir={first}", f"paths.log_dir={tmp_path}/logs"],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen, output = 0, []
    try:
        for line in proc.stdout:  # stdout is a pipe: the plain progress lines, one a step
            output.append(line)
            seen = max(seen, _plain_progress_steps(line) or 0)
            if seen >= kill_after:
                proc.send_signal(signal.SIGKILL)
                break
    finally:
        proc.kill()
        proc.wait(timeout=60)
    assert seen >= kill_after, "".join(output[-40:])
    checkpoints = sorted((first / "checkpoints").glob("*.ckpt"))
    assert checkpoints, "".join(output[-40:])
    states = {p.name: load_checkpoint(p) for p in checkpoints}  # every checkpoint on disk is readable
    start = states["last.ckpt"]["global_step"]
    assert 0 <= seen - start <= every  # at most N steps are repeated

    resumed = compose_config("train", overrides + [f"ckpt_path={first / 'checkpoints' / 'last.ckpt'}"], tmp_path / "second")
    train(resumed)
    final = load_checkpoint(tmp_path / "second" / "checkpoints" / "last.ckpt")
    assert final["global_step"] == max_steps and final["epoch"] == 2
    assert {float(s["step"]) for s in final["optimizer_states"][0]["state"].values()} == {float(max_steps)}  # Adam went on
    # the schedule went on too: halved after epochs 0 and 1, as in an uninterrupted run of the same overrides
    # (measured: last_epoch 2, lr 2.5e-5); a scheduler restarted at the resume (in epoch 1) would say 1, 5e-5
    assert final["lr_schedulers"][0]["last_epoch"] == 2
    assert final["optimizer_states"][0]["param_groups"][0]["lr"] == pytest.approx(1e-4 * 0.5**2)


def test_sigterm_to_the_whole_job_with_loader_workers_writes_last_ckpt(tiny_world, tmp_path):
    """SLURM's scancel and systemd signal every process of the job, the DataLoader's workers too. A worker
    killed by it made PyTorch raise "DataLoader worker ... is killed by signal: Terminated" in train.py
    while it wrote the stop checkpoint (seen on a quickstart); the workers ignore it
    (datamodule.ignore_stop_signals), so train.py writes last.ckpt at that step and exits 0."""
    overrides = [o for o in tiny_overrides(tiny_world) if o not in ("~callbacks.progress_bar", "data.num_workers=0")] + [
        "data.num_workers=1", "trainer.limit_train_batches=50", "trainer.max_epochs=-1", "+trainer.max_steps=200",
        "callbacks.last_checkpoint.every_n_train_steps=1000", "callbacks.progress_bar.every_n_steps=1",
    ]
    run = tmp_path / "run"
    env = {**os.environ, "WANDB_MODE": "disabled", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "train.py", *overrides, f"hydra.run.dir={run}", f"paths.log_dir={tmp_path}/logs"],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)  # its own process group: the job
    seen, output = 0, []
    try:
        for line in proc.stdout:
            output.append(line)
            seen = max(seen, _plain_progress_steps(line) or 0)
            if seen >= 3:
                os.killpg(proc.pid, signal.SIGTERM)  # train.py and its loader worker alike
                break
        output.extend(proc.stdout)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=60)
    log = "".join(output[-40:])
    assert seen >= 3, log
    assert proc.returncode == 0, log
    assert "killed by signal" not in "".join(output)
    last = load_checkpoint(run / "checkpoints" / "last.ckpt")
    assert seen <= last["global_step"] < 200, log  # written at the step the signal arrived, not at the end
