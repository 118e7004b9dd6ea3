# @package _global_
# Issue 9 D, "where it converges": the quickstart's recipe (same world, resolution, losses and network
# starts) trained within 2.5 hours on 2 cores instead of 20 minutes, keeping a checkpoint every
# 1,000 steps so that the learning curve can be evaluated on held-out worlds (BENCHMARKS.md, issue 9 D).
#   python train.py experiment=long
defaults:
  - quickstart
  - _self_

trainer:
  max_epochs: 1000
callbacks:
  time_budget:
    total: "00:02:30:00"
  step_checkpoint:
    _target_: lightning.pytorch.callbacks.ModelCheckpoint
    dirpath: ${paths.output_dir}/checkpoints
    filename: "step_{step:06d}"
    auto_insert_metric_name: false
    every_n_train_steps: 1000
    save_top_k: -1
task_name: train_long
