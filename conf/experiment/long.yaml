# @package _global_
# Issue 9 D, "where it converges": the quickstart's recipe (same world, resolution, losses and network
# starts) trained within 2.5 hours on 2 cores instead of 20 minutes, keeping a checkpoint every
# 1,000 steps so that the learning curve can be evaluated on held-out worlds, and decaying the learning rate
# for the budget's last tenth (BENCHMARKS.md, issue 9 D).
#   python train.py experiment=long
defaults:
  - quickstart
  - _self_

# Eighty training drives of 60 frames instead of the quickstart's ten (4,950 frames to render with the validation
# and test drives, about 6.5 min here): with ten, the Pose-CNN's step length regressed to the drives' mean speed
# (1.5-1.6x too long on slow held-out drives); twenty brought metric VO from 52.5 / 49.2 % to 23.7 / 16.6 % on
# them, forty the best normal and depth of the three, and eighty of half the length, the same frames, the Pose-CNN's
# yaw on new roads (BENCHMARKS.md, issue 9 D, "Twenty training drives", "Forty training drives", "Eighty drives").
# The quickstart keeps ten: its 20 minutes include the world's rendering.
data:
  world:
    # The world's seed (the quickstart's is 2024): 2052's eighty drives turn right on 823 frame pairs and left on 779
    # (|yaw| > 0.3 deg), with the quickstart's speeds (0.87 +- 0.34 m a frame); most seeds' eighty turn left more
    # (ten of the fourteen seeds 2041-2054; left / right 0.44-1.82), and long33, trained on a world that turned left on 43 % more pairs,
    # under-turned right turns (BENCHMARKS.md, issue 9 D, "A turn-balanced training world", "Eighty drives").
    seed: 2052
    train_frames: [60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60]
# E_c, the vehicle contact ceiling, against the moving cars that photometric training puts too far (their Abs Rel
# 0.39-0.86 on the held-out worlds without it, 0.21-0.24 with it), and E_a, the height prior, which holds the
# gauge that E_c alone walked from h_t 1.65 to 1.34 m (long44, long45: BENCHMARKS.md, issue 9 D, "The vehicle
# contact ceiling E_c", "The road step at the metric height, and the height prior E_a"). Weights chosen, not swept.
loss:
  vehicle_contact: 0.1
  height_prior: 0.1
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
  # The learning rate x0.1 once 90 % of the budget has passed (2 h 15 min): the paper's late decay, which
  # conf/optim's StepLR gives after epoch 15 and 2.5 hours on 2 cores (epoch 8) never reach. 0.9 is where
  # it was measured (BENCHMARKS.md, issue 9 D, "A late learning-rate decay").
  budget_decay:
    _target_: roadsfm.budget.BudgetDecay
    at: 0.9
    gamma: 0.1
task_name: train_long
