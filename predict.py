"""Predict with roadsfm: `python predict.py ckpt_path=CKPT input=PATH [intrinsics=...] [device=cuda]` (conf/predict.yaml).

Writes metric depth, the trajectory (KITTI and TUM), road planes, homographies, bird's-eye views, a video and
summary.json into output_dir (the run folder by default).
"""

import hydra
from omegaconf import DictConfig

from roadsfm.config import register_resolvers
from roadsfm.prediction import predict

register_resolvers()


@hydra.main(version_base="1.3", config_path="conf", config_name="predict")
def main(cfg: DictConfig) -> None:
    predict(cfg)


if __name__ == "__main__":
    main()
