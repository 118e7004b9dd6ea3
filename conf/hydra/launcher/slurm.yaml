# SLURM through the submitit launcher: python train.py -m hydra/launcher=slurm trainer=ddp ...
defaults:
  - submitit_slurm

timeout_min: 1440
nodes: 1
tasks_per_node: ${oc.select:trainer.devices,1}
gpus_per_node: ${oc.select:trainer.devices,1}
cpus_per_task: 8
mem_gb: 64
partition: null
name: roadsfm_${task_name}
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
