# python evaluate.py ckpt_path=PATH [data=synthetic|kitti_raw|kitti_odom] [evaluations=[depth,vo,homography,ground]]
defaults:
  - _self_
  - paths: default
  - data: synthetic
  - logger: null   # logger=wandb also logs the tables and figures to wandb
  - hydra: default

task_name: evaluate
seed: 42
camera_height: 1.65
normal_prior: [0.0, -1.0, 0.0]
ckpt_path: null
weights: averaged   # the checkpoint's state_dict: the weight average where training kept one (callbacks.weight_averaging); `trained`: the weights training reached
# a checkpoint of the xi = 0 ablation (experiment=monodepth2), reported beside ours in the VO table
ablation_ckpt_path: null
evaluations: [depth, vo, homography, ground]
device: cpu
batch_size: 4
precision: 32   # 32 or bf16 (networks only; geometry stays float32)
compile: false  # torch.compile the three networks, weights frozen: faster batches after a one-off compile per batch shape
post_process: false      # depth also from each mirrored frame, the two disparities blended (Monodepth2's --post_process; twice the depth cost)
road_step: true           # also report VO with each step's length read off the road by the homography layer (roadsfm.road_step)
road_step_downsample: 1   # the road step's sweep scored at the working resolution (E_t's training-time 2 gave slow steps 1-11 % short)
vo_sequences: null        # null: the dataset's test sequences (KITTI odometry: 09, 10)
homography_pairs: null    # folder of pairs written by `python -m roadsfm.evaluation.pairs`; null: built into the run folder
max_frames: null          # cap frames per sequence (quick looks)
progress: true            # progress bars over long sequences
