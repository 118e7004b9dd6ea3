# @package _global_
# The paper's settings (Sec. 4): KITTI raw, Eigen-Zhou split, 640x192, batch 8, 20 epochs, Adam 1e-4,
# mu = 1.0, lambda = 0.001, xi = 0.1, alpha = 0.85, scale from the camera height; GPU, bf16.
# The paper trains on the pair (I_{t-1}, I_t): frame_ids [0, -1].
# python train.py experiment=paper_kitti data.root=/data/kitti_raw data.splits_dir=/data/monodepth2/splits
defaults:
  - override /data: kitti_raw
  - override /trainer: gpu

data:
  height: 192
  width: 640
  batch_size: 8
  frame_ids: [0, -1]
  split: eigen_zhou
loss:
  mu: 1.0
  lambda: 0.001
  xi: 0.1
  alpha: 0.85
  scale_mode: height
optim:
  optimizer:
    lr: 1.0e-4
trainer:
  max_epochs: 20
camera_height: 1.65
task_name: train_paper_kitti
