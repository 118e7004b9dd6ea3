"""The training job behind train.py: build everything from the config, fit, finish the loggers."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import hydra
import lightning as L
from lightning.pytorch import Callback
from lightning.pytorch.utilities.exceptions import SIGTERMException
from omegaconf import DictConfig, OmegaConf

from roadsfm.budget import TimeBudget
from roadsfm.checkpoint import LastCheckpoint, check_compatible, load_checkpoint

log = logging.getLogger(__name__)


def instantiate_group(cfg: DictConfig | None) -> list:
    """Instantiate every `_target_` entry of a dict-of-configs group (callbacks, loggers)."""
    if not cfg:
        return []
    return [hydra.utils.instantiate(entry) for entry in cfg.values() if entry is not None and "_target_" in entry]


def build_model(cfg: DictConfig):
    """The LightningModule from cfg.model, cfg.loss and cfg.optim (the resolved config is kept for checkpoints)."""
    model = hydra.utils.instantiate(
        cfg.model, loss=cfg.loss, optimizer=cfg.optim.optimizer, scheduler=cfg.optim.get("scheduler"),
        lr_scale=OmegaConf.to_container(cfg.optim.lr_scale) if cfg.optim.get("lr_scale") else None,
    )
    model.build_config = {
        key: OmegaConf.to_container(cfg[key], resolve=True) for key in ("model", "loss", "optim") if key in cfg
    }
    model.build_config["camera_height"] = float(cfg.camera_height)
    model.build_config["normal_prior"] = [float(x) for x in cfg.normal_prior]
    # what inference needs beside the weights (roadsfm.inference.ModelSpec); K is added by RecordCamera
    model.build_config["data"] = {
        "height": int(cfg.data.height), "width": int(cfg.data.width), "frame_ids": [int(f) for f in cfg.data.frame_ids],
    }
    return model


class RecordCamera(Callback):
    """Puts the working-resolution K of the first unflipped training sample into the checkpoint's config, the
    camera a user's images are assumed to share when predict.py is given no intrinsics."""

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        config = pl_module.build_config
        if config is None or "K" in config.setdefault("data", {}):
            return
        unflipped = (~batch["flipped"]).nonzero() if "flipped" in batch else [[0]]
        if len(unflipped):
            config["data"]["K"] = batch["K"][int(unflipped[0][0])].double().cpu().tolist()


def evaluate_command(cfg: DictConfig, last_ckpt: Path) -> str:
    """The evaluate.py command line for a checkpoint of this run: the same data (group, root, preset or camera,
    world overrides); resolution, camera height and frame ids come from the checkpoint itself."""
    from hydra.core.hydra_config import HydraConfig

    parts = ["python evaluate.py", f"ckpt_path={last_ckpt.resolve()}"]
    world = []
    if HydraConfig.initialized():
        hc = HydraConfig.get()
        parts.append(f"data={hc.runtime.choices.get('data', 'synthetic')}")
        world = [o for o in hc.overrides.task if o.lstrip("+").startswith("data.world")]
    if cfg.data.get("root"):
        parts.append(f"data.root={Path(str(cfg.data.root)).resolve()}")
    parts += [f"data.{key}={cfg.data[key]}" for key in ("preset", "camera") if cfg.data.get(key) is not None]
    return " ".join(parts + world)


def finish_wandb(loggers) -> None:
    """Close wandb runs so that each multirun job is a run of its own."""
    from lightning.pytorch.loggers import WandbLogger

    if any(isinstance(lg, WandbLogger) for lg in loggers):
        import wandb

        wandb.finish()


def train(cfg: DictConfig) -> dict[str, float]:
    """Fit the model described by `cfg`; returns the final logged metrics as floats."""
    if cfg.get("seed") is not None:
        L.seed_everything(cfg.seed, workers=True)
    datamodule = hydra.utils.instantiate(cfg.data)
    model = build_model(cfg)
    ckpt_path = cfg.get("ckpt_path")
    if ckpt_path:
        check_compatible(model, load_checkpoint(ckpt_path), ckpt_path)
    loggers = instantiate_group(cfg.get("logger"))
    callbacks = instantiate_group(cfg.get("callbacks")) + [RecordCamera()]
    trainer: L.Trainer = hydra.utils.instantiate(cfg.trainer, logger=loggers or False, callbacks=callbacks)
    for lg in loggers:
        lg.log_hyperparams(OmegaConf.to_container(cfg, resolve=True))
    last = next((cb for cb in trainer.callbacks if isinstance(cb, LastCheckpoint)), None)
    start = time.perf_counter()
    try:
        trainer.fit(model, datamodule=datamodule, ckpt_path=ckpt_path)
    except SIGTERMException:  # SIGTERM / SIGUSR1: LastCheckpoint has written last.ckpt; a clean exit
        log.warning("training stopped by a signal at step %d; resume with ckpt_path=%s", trainer.global_step,
                    last.path if last is not None else "<a checkpoint>")
    finally:
        finish_wandb(loggers)
    # the figure a time-limited run (the quickstart's 20 minutes) is judged by
    log.info("reached optimizer step %d (epoch %d) in %.0f s", trainer.global_step, trainer.current_epoch,
             time.perf_counter() - start)
    budget = next((cb for cb in trainer.callbacks if isinstance(cb, TimeBudget)), None)
    if budget is not None:
        log.info("time budget: %.0f s of %.0f s used (callbacks.time_budget)", budget.elapsed(), budget.total_s)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
    checkpoint_cb = trainer.checkpoint_callback
    if checkpoint_cb is not None and trainer.is_global_zero:
        last_path = Path(last.path) if last is not None else Path(checkpoint_cb.dirpath or ".") / "last.ckpt"
        log.info("best checkpoint: %s; last: %s", checkpoint_cb.best_model_path, last_path)
        if last_path.is_file():
            print(f"Evaluate this run's last checkpoint with:\n  {evaluate_command(cfg, last_path)}", flush=True)
    return metrics
