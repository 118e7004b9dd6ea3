# Weights & Biases. Offline (no account, no network) unless you have logged in with `wandb login`;
# upload offline runs later with `wandb sync <run dir>/wandb/offline-run-*`.
wandb:
  _target_: lightning.pytorch.loggers.WandbLogger
  project: roadsfm
  name: null
  save_dir: ${paths.output_dir}
  offline: ${roadsfm.wandb_offline:}
  log_model: false
  tags: []
  group: null
