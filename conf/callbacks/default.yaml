model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "epoch_{epoch:03d}"
  auto_insert_metric_name: false
  monitor: val/loss
  mode: min
  save_top_k: 1
  save_last: false   # last.ckpt is the callback below: Lightning's save_last only follows new best scores
last_checkpoint:     # checkpoints/last.ckpt: what a killed or pre-empted run resumes from (ckpt_path=...)
  _target_: roadsfm.checkpoint.LastCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  # Also rewritten after each validation, at the end and on SIGTERM / SIGUSR1. 300 steps lose at most about
  # 7.5 minutes on the CPU quickstart (1.5 s a step at 320x96, 2 cores), the slower case: on a GPU a step of
  # KITTI at 640x192, batch 8 (about 0.8 TFLOP, METHOD.md) takes well under a second, so 300 steps are
  # minutes of a 5,000-step epoch. Each write is a full checkpoint (about 0.45 GB: weights + Adam moments).
  every_n_train_steps: 300
learning_rate_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: epoch
progress_bar:        # the rich bar on a terminal; without one (nohup, SLURM, CI) a plain line every N steps
  _target_: roadsfm.progress.progress_bar
  every_n_steps: 50
