"""Train roadsfm: `python train.py [experiment=quickstart] [loss.xi=0.1] [-m sweeps ...]` (configs in conf/)."""

import time

STARTED = time.monotonic()  # before the imports: the quickstart's time budget counts the whole command

import hydra  # noqa: E402
from omegaconf import DictConfig  # noqa: E402

from roadsfm.budget import mark_command_start  # noqa: E402
from roadsfm.config import register_resolvers  # noqa: E402
from roadsfm.training import train  # noqa: E402

register_resolvers()
mark_command_start(STARTED)


@hydra.main(version_base="1.3", config_path="conf", config_name="train")
def main(cfg: DictConfig) -> float | None:
    metrics = train(cfg)
    return metrics.get("val/loss")  # the value a Hydra sweeper optimises


if __name__ == "__main__":
    main()
