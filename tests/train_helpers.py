"""Compose the project's real Hydra configs for tests, with run folders under a temporary path."""

from __future__ import annotations

from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from hydra.core.hydra_config import HydraConfig
from lightning.pytorch import Callback
from omegaconf import DictConfig, open_dict

from roadsfm.config import CONFIG_DIR, register_resolvers

REPO = Path(CONFIG_DIR).parent


def tiny_overrides(world: Path) -> list[str]:
    """Overrides that train on the tiny world quickly: small batches, no workers, two steps an epoch."""
    return [
        f"data.root={world}",
        "data.height=64",
        "data.width=160",
        "data.batch_size=2",
        "data.num_workers=0",
        "data.persistent_workers=false",
        "model.compile_photometric=false",  # compiling costs tens of seconds; tests/test_fused_losses.py checks the numbers
        "trainer.max_epochs=1",
        "+trainer.limit_train_batches=2",
        "+trainer.limit_val_batches=1",
        "trainer.num_sanity_val_steps=0",
        "trainer.log_every_n_steps=1",
        "~callbacks.progress_bar",
        "callbacks.model_checkpoint.save_top_k=0",  # last.ckpt only: a full checkpoint is ~0.45 GB
    ]


def compose_config(name: str, overrides: list[str], output_dir: Path) -> DictConfig:
    """The composed config `name` (train / eval) as Hydra would build it, writing under output_dir."""
    register_resolvers()
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose(name, overrides=overrides, return_hydra_config=True)
    output_dir.mkdir(parents=True, exist_ok=True)
    with open_dict(cfg):
        cfg.hydra.runtime.output_dir = str(output_dir)
        cfg.hydra.runtime.cwd = str(REPO)
        cfg.paths.log_dir = str(output_dir / "logs")
    HydraConfig.instance().set_config(cfg)
    with open_dict(cfg):
        del cfg["hydra"]  # as @hydra.main hands it to the task: the hydra node lives in HydraConfig
    return cfg


class WeightChanges(Callback):
    """Records, per network of the RoadSfMModule, whether training changed any of its weights.

    Add as `+callbacks.weight_changes._target_=train_helpers.WeightChanges`; read `WeightChanges.last`.
    """

    last: dict[str, bool] = {}

    def on_fit_start(self, trainer, pl_module) -> None:
        self._before = {k: v.detach().clone() for k, v in pl_module.state_dict().items()}

    def on_fit_end(self, trainer, pl_module) -> None:
        after = pl_module.state_dict()
        WeightChanges.last = {
            net: any(
                not torch.equal(before, after[k])
                for k, before in self._before.items()
                if k.startswith(net) and before.is_floating_point() and "running" not in k
            )
            for net in ("depth_net", "pose_net", "ground_net")
        }


def run_predict(ckpt, input_path, out: Path, *extra: str, run_dir: Path | None = None) -> dict:
    """predict.py's job writing into `out` (Hydra's run folder: run_dir, else out)."""
    from roadsfm.prediction import predict

    cfg = compose_config("predict", [f"ckpt_path={ckpt}", f"input={input_path}", f"output_dir={out}", *extra], run_dir or out)
    return predict(cfg)


def interrupt_predict_at_frame(monkeypatch, index: int) -> None:
    """Make predict.py's writer raise KeyboardInterrupt (a Ctrl-C) when it reaches frame `index`."""
    from roadsfm import prediction

    original = prediction.RunWriter.frame

    def frame(self, prediction_, frame_index, timestamp):
        if frame_index == index:
            raise KeyboardInterrupt
        original(self, prediction_, frame_index, timestamp)

    monkeypatch.setattr(prediction.RunWriter, "frame", frame)
