# @package _global_
# The CPU quickstart (README's main command): the default synthetic world (generated on first use),
# trained at 320x96 on 2 cores within a 20-minute budget for the whole command, world generation and the
# final validation included (callbacks.time_budget; the networks in bf16 where the CPU has native bf16,
# AMX or AVX512_BF16; float32 elsewhere, where bf16 was 2-9x slower: BENCHMARKS.md, issue 10),
# from scratch (no ImageNet weights on an offline machine). The losses are the default loss group's
# (the paper's plus the road depth-plane term E_r; loss=paper for the paper's alone), the optimizer
# the paper's; what else differs is how the networks start, so that a metric model gets somewhere in
# a few hundred Adam steps (BENCHMARKS.md has the figures and the probes behind each choice):
#   - depth starts at 10 m instead of Monodepth2's scale-free 0.2 m;
#   - the Pose-CNN's outputs are scaled by 0.1 (rotation) and 5 (translation, metres) instead of
#     0.01: at 0.01 a translation of a metre a frame is ~100k Adam steps away;
#   - the Ground-CNN's per-frame residuals are held for the first 300 steps, while E_v alone trains its
#     learned mounting (the other losses see the plane detached) and the homography
#     loss pulls the translation to metric scale, and its residual units favour the height
#     (0.5 m a unit) over the angles (0.005 rad a unit), so that a scale mismatch between depth
#     and translation is taken up by h_t (as the scale step intends) rather than by tilting the plane.
#   - the Ground-CNN's head reads its features pooled over four cells side by side ([1, 4]) instead of the paper's
#     global average, which keeps the pitch but not the roll (BENCHMARKS.md, issue 9 D).
# Evaluate it with
#   python evaluate.py ckpt_path=logs/train_quickstart/runs/<run>/checkpoints/last.ckpt   (the resolution comes from the checkpoint; training prints this command)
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
  ground_warmup_steps: 300
  depth_net:
    init_depth: 10.0
  pose_net:
    output_scale: 0.1
    translation_scale: 5.0
  ground_net:
    angle_scale: 0.005
    height_scale: 0.5
    learn_mounting: true   # the car's mounting as one (pitch, roll, height) parameter: E_v moves it up to lr rad a step
    pool_grid: [1, 4]      # the head sees four side-by-side cells, not one global average: the left/right layout a per-frame roll needs
trainer:
  precision: ${roadsfm.cpu_precision:}   # bf16-mixed with native bf16, else 32-true (roadsfm.hardware)
  max_epochs: 5
  max_time: null            # the budget below counts the whole command; max_time would count training alone
  limit_val_batches: 20
  log_every_n_steps: 10
callbacks:
  time_budget:              # stops training so that the command ends within `total` (roadsfm.budget)
    _target_: roadsfm.budget.TimeBudget
    total: "00:00:20:00"
    margin_s: 20.0          # kept for the end-of-training checkpoint and teardown
task_name: train_quickstart
