# @package _global_
# The CPU quickstart (README's main command): the default synthetic world (generated on first use),
# trained at 320x96 with the networks in bf16 for at most 16 minutes on 2 cores; from scratch (no
# ImageNet weights on an offline machine), otherwise the paper's settings. Evaluate it with
#   python evaluate.py ckpt_path=logs/train_quickstart/runs/<run>/checkpoints/last.ckpt data.height=96 data.width=320
defaults:
  - override /data: synthetic
  - override /trainer: cpu

data:
  preset: default
  height: 96
  width: 320
  batch_size: 8
  num_workers: 1          # one loader process beside the two compute threads
  persistent_workers: true
model:
  compile_photometric: true
trainer:
  precision: bf16-mixed
  max_epochs: 5
  max_time: "00:00:16:00"   # a guard: stops cleanly (with a checkpoint) if the machine is slower
  limit_val_batches: 20
  log_every_n_steps: 10
task_name: train_quickstart
