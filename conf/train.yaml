# python train.py [group=option ...] [key=value ...]: every object below is built from config.
defaults:
  - _self_
  - paths: default
  - data: synthetic
  - model: roadsfm
  - loss: default
  - optim: adam
  - trainer: cpu
  - logger: csv
  - callbacks: default
  - hydra: default
  - experiment: null

task_name: train
seed: 42
# calibrated camera height h_c (metres) and ground normal N_bar in the camera frame (METHOD.md)
camera_height: 1.65
normal_prior: [0.0, -1.0, 0.0]
# resume: path of a checkpoint written by this project (optimizer, epoch and step are restored)
ckpt_path: null
