"""Train roadsfm: `python train.py [experiment=quickstart] [loss.xi=0.1] [-m sweeps ...]` (configs in conf/)."""

import hydra
from omegaconf import DictConfig

from roadsfm.config import register_resolvers
from roadsfm.training import train

register_resolvers()


@hydra.main(version_base="1.3", config_path="conf", config_name="train")
def main(cfg: DictConfig) -> float | None:
    metrics = train(cfg)
    return metrics.get("val/loss")  # the value a Hydra sweeper optimises


if __name__ == "__main__":
    main()
