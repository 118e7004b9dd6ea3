_target_: lightning.pytorch.Trainer
default_root_dir: ${paths.output_dir}
accelerator: cpu
devices: 1
max_epochs: 20
precision: 32-true     # bf16-mixed runs the networks in bf16 (AMX CPUs); geometry and losses stay float32
log_every_n_steps: 10
check_val_every_n_epoch: 1
num_sanity_val_steps: 2   # Lightning's default; the time budget's first validation estimate counts the first batch's one-off costs once, not per batch
deterministic: false
gradient_clip_val: null
plugins:
  - _target_: roadsfm.checkpoint.AtomicCheckpointIO
