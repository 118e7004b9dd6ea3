# Adam, lr 1e-4 (paper); step decay as Monodepth2 (x0.1 after 15 of 20 epochs)
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0e-4
scheduler:
  _target_: torch.optim.lr_scheduler.StepLR
  _partial_: true
  step_size: 15
  gamma: 0.1
# factors on lr by module name (roadsfm.optimization), e.g. optim.lr_scale.pose_net=3; all 1: one lr (the paper)
lr_scale:
  depth_net: 1.0
  pose_net: 1.0
  ground_net: 1.0
