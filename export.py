"""Export roadsfm: `python export.py ckpt_path=CKPT [format=onnx|torchscript] [out=DIR]` (conf/export.yaml).

One graph per network (depth, pose, ground), fp32 with a dynamic batch, each checked against PyTorch
(onnxruntime for ONNX: the optional extra `[export]`).
"""

import hydra
from omegaconf import DictConfig

from roadsfm.config import register_resolvers
from roadsfm.export import export

register_resolvers()


@hydra.main(version_base="1.3", config_path="conf", config_name="export")
def main(cfg: DictConfig) -> None:
    export(cfg)


if __name__ == "__main__":
    main()
