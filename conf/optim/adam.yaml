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
