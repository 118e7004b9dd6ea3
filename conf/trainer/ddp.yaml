# Lightning DDP: python train.py trainer=ddp trainer.devices=2 (GPUs; on CPU add trainer.accelerator=cpu)
defaults:
  - cpu
accelerator: auto
devices: 2
num_nodes: 1
strategy: ddp
sync_batchnorm: false
use_distributed_sampler: true
