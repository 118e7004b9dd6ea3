# python predict.py ckpt_path=CKPT input=PATH [intrinsics=CALIB|[fx,fy,cx,cy]] [device=cuda] [precision=bf16]
# Metric depth, trajectory, road plane, homography and bird's-eye view of your own images or video.
defaults:
  - _self_
  - paths: default
  - hydra: default

task_name: predict
ckpt_path: null
# an image, a folder of images (sorted by name), a glob, a .txt list of images, a video (mp4/avi/mkv/mov),
# or a KITTI odometry sequence / raw drive folder (intrinsics from its calib files)
input: null
# null: the input's own calib (KITTI folders), else the checkpoint's K rescaled to the input (with a warning);
# a KITTI calib file (P2 / P_rect_02); or [fx, fy, cx, cy] in pixels at the input's native resolution
intrinsics: null
output_dir: ${paths.output_dir}   # default: the run folder
device: cpu         # cpu | cuda | cuda:N
precision: 32       # 32 | bf16 (networks only; geometry stays float32)
compile: false      # torch.compile the three networks, weights frozen: faster frames after a one-off compile (BENCHMARKS.md)
camera_height: null # h_c in metres; null: the checkpoint's
post_process: false # depth also from each mirrored frame, the two disparities blended (Monodepth2's --post_process; twice the depth cost)
stride: 1           # every stride-th frame of the input
max_frames: null
video: null         # write video.mp4 (input | depth | BEV); null: when the input is a video
video_fps: null     # null: the input video's rate, else 10 (KITTI)
depth_color_range: [1.0, 80.0]   # metres: one fixed colour range for the whole run (near bright)
bev:
  x_range: [-10.0, 10.0]   # lateral, metres (right positive)
  z_range: [3.0, 40.0]     # forward, metres
  resolution: 0.05         # metres a pixel
save_npy: false     # depth/NNNNNN.npy, float32 metres
cloud:
  enabled: false    # cloud/NNNNNN.ply: coloured metric points
  stride: 2         # every stride-th pixel in each direction
  max_depth: 80.0   # metres
  edge_threshold: 0.05   # a pixel whose depth differs from a neighbour's by more than this fraction is a flying pixel
progress_every: 25  # without a terminal: a plain progress line every N frames
rerun:
  enabled: false    # recording.rrd: a Rerun recording (image, depth, pose, pinhole, trajectory); needs pip install 'roadsfm[viz]'
  jpeg_quality: 90  # images JPEG-compressed in the recording (null: raw RGB, about 1.4 MB a KITTI frame)
