# @package _global_
# The Monodepth2-equivalent ablation: no Ground-CNN, no homography, road depth-plane, vertical-structure or
# road step-sweep loss, no height scale step.
model:
  ground_net: null
loss:
  xi: 0.0
  road_depth: 0.0
  vertical: 0.0
  step_sweep: 0.0
  scale_mode: none
task_name: train_monodepth2
