# @package _global_
# The Monodepth2-equivalent ablation: no Ground-CNN, no homography loss, no height scale step.
model:
  ground_net: null
loss:
  xi: 0.0
  scale_mode: none
task_name: train_monodepth2
