"""The training job behind train.py: build everything from the config, fit, finish the loggers."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import hydra
import lightning as L
from lightning.pytorch.utilities.exceptions import SIGTERMException
from omegaconf import DictConfig, OmegaConf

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
        cfg.model, loss=cfg.loss, optimizer=cfg.optim.optimizer, scheduler=cfg.optim.get("scheduler")
    )
    model.build_config = {
        key: OmegaConf.to_container(cfg[key], resolve=True) for key in ("model", "loss", "optim") if key in cfg
    }
    model.build_config["camera_height"] = float(cfg.camera_height)
    return model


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
    callbacks = instantiate_group(cfg.get("callbacks"))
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
    # the figure a time-limited run (the quickstart's 16 minutes) is judged by
    log.info("reached optimizer step %d (epoch %d) in %.0f s", trainer.global_step, trainer.current_epoch,
             time.perf_counter() - start)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items()}
    checkpoint_cb = trainer.checkpoint_callback
    if checkpoint_cb is not None and trainer.is_global_zero:
        log.info("best checkpoint: %s; last: %s", checkpoint_cb.best_model_path,
                 last.path if last is not None else Path(checkpoint_cb.dirpath or ".") / "last.ckpt")
    return metrics
