model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "epoch_{epoch:03d}"
  auto_insert_metric_name: false
  monitor: val/loss
  mode: min
  save_top_k: 1
  save_last: false   # last.ckpt is the callback below: Lightning's save_last only follows new best scores
last_checkpoint:     # checkpoints/last.ckpt: the latest weights, rewritten after every validation
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: last
  monitor: null
  save_top_k: 1
  enable_version_counter: false
learning_rate_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: epoch
progress_bar:
  _target_: lightning.pytorch.callbacks.RichProgressBar
