"""Evaluate roadsfm: `python evaluate.py ckpt_path=PATH [data=synthetic|kitti_raw|kitti_odom] [evaluations=[depth,vo]]`.

Prints the paper's tables and writes metrics.json, report.md and figures into the run folder.
Without ckpt_path the classical baselines (ORB-VO, ORB/SIFT + RANSAC) are evaluated alone.
"""

import hydra
from omegaconf import DictConfig

from roadsfm.config import register_resolvers
from roadsfm.evaluation.runner import evaluate

register_resolvers()


@hydra.main(version_base="1.3", config_path="conf", config_name="eval")
def main(cfg: DictConfig) -> None:
    evaluate(cfg)


if __name__ == "__main__":
    main()
